"""The thesis's protocol: which reference a global policy is evaluated on, which readings an
arm from scratch sees, and one grid for the experts' and the global task's points."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tdcr.envs.evaluation import ReferenceEvaluator, step_reference
from tdcr.experiments.beyond import beyond_arms, global_arms
from tdcr.experiments.study import Arm, StudyConfig, trial_specs
from tdcr.experts.trajectories import ExpertConfig, grid_commands
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sysid.synthetic import linear_narx


@pytest.fixture
def model_spec(tmp_path):
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    return RunSpec(backend="model", model_path=str(path), task="global")


def test_a_global_policy_is_evaluated_on_the_step_reference_in_simulation(model_spec):
    assembled = assemble(model_spec)
    goals = np.array(assembled.description["evaluation_goals_mm"])
    assert assembled.description["evaluation_reference"] == "step"
    assert isinstance(assembled.evaluator, ReferenceEvaluator)
    np.testing.assert_array_equal(assembled.evaluator.reference_mm, step_reference(goals))


def test_a_global_policy_is_evaluated_on_the_skew_sine_reference_on_the_plant():
    assembled = assemble(RunSpec(backend="plant", task="global", reward_axes="xz"))
    goals = np.array(assembled.description["evaluation_goals_mm"])
    reference = assembled.evaluator.reference_mm
    assert assembled.description["evaluation_reference"] == "skew"
    assert reference.shape == (12 * 200, 3)
    # skew sines: a move over the first half of each slot, then a hold on the goal
    np.testing.assert_allclose(reference[100:200], np.tile(goals[0], (100, 1)))
    np.testing.assert_allclose(reference[199::200], goals)
    distance = np.linalg.norm(goals[0] - reference[0])
    assert distance > 1.0  # starts at neutral, away from the first goal
    assert np.linalg.norm(reference[1] - reference[0]) < 0.01 * distance  # from rest


def test_the_evaluation_reference_can_be_chosen(model_spec):
    assembled = assemble(replace(model_spec, evaluation_reference="skew"))
    assert assembled.description["evaluation_reference"] == "skew"
    goals = np.array(assembled.description["evaluation_goals_mm"])
    assert not np.allclose(assembled.evaluator.reference_mm, step_reference(goals))


def test_arms_from_scratch_see_only_valid_readings_and_warm_starts_extrapolated_ones(tmp_path):
    students = [str(tmp_path / f"s{k}.pt") for k in range(2)]
    prior = [str(tmp_path / "demos.parquet")]
    arms = {
        **beyond_arms(students, prior, students[0], None),
        **{f"global_{name}": arm for name, arm in global_arms(students, prior).items()},
        "extrapolating_random": Arm(spec={"invalid_mode": "extrapolate"}),
    }
    config = StudyConfig(arms=arms, seeds=2, episodes=1, spec=RunSpec(backend="plant", task="local"))
    modes = {trial["arm"]: trial["spec"]["invalid_mode"] for trial in trial_specs(config, tmp_path)}
    scratch = {"random", "droq", "crossq", "global_random", "global_shaped"}
    assert {name for name, mode in modes.items() if mode == "valid_only"} == scratch
    assert modes["student"] == modes["jump_start"] == modes["residual"] == "extrapolate"
    assert modes["extrapolating_random"] == "extrapolate"  # overridden per arm


def test_the_global_task_uses_the_experts_grid(model_spec):
    assembled = assemble(model_spec)
    commands = np.array(assembled.description["points_commands_mm"])
    np.testing.assert_allclose(commands, grid_commands(ExpertConfig(), 8.0, 2))
    assert np.abs(commands).max() == pytest.approx(4.0)  # ±50 % of the 8 mm limit


TRACKING = ("mean_error_mm", "rms_error_mm", "steady_state_error_mm", "overshoot_mm", "return")


def tracking(entry: dict) -> dict:
    return {key: entry[key] for key in TRACKING}


def test_one_policy_file_on_one_twin_scores_the_same_in_every_stage(tmp_path, capsys):
    """The sim expert's zero-shot runs, the ``mpc`` stage's controller table, the student's
    evaluation and ``tdcr evaluate`` all score a controller on the protocol of
    :mod:`tdcr.policies.protocol`: the same policy file on the same twin gives the same
    numbers in each (to the bit: the twin is deterministic and restored before every run).
    They used to differ by 0.6 mm (goals from the model's grid, a bare backend)."""
    import json

    from tdcr.apg.config import ApgConfig
    from tdcr.apg.sim_expert import train_apg_sim_expert
    from tdcr.cli import main
    from tdcr.plant import TwinConfig
    from tdcr.policies.evaluate import student_rollouts
    from tdcr.policies.mpc import policy_rollouts

    model_path = tmp_path / "model.npz"
    linear_narx().save(model_path)
    spec = RunSpec(backend="model", model_path=str(model_path), task="global")
    config = ApgConfig(iterations=2, batch=4, horizon=20, goal_bank=4, evaluations=2)
    twin = TwinConfig()
    sim_expert = train_apg_sim_expert(spec, config, tmp_path / "expert", 0, twin, "test")
    policy = tmp_path / "expert" / "best_policy.pt"

    table = policy_rollouts(model_path, {"expert": policy}, tmp_path / "mpc", twin.to_dict())["expert"]
    student = student_rollouts(policy, model_path, tmp_path / "clone", twin)
    assert main(["evaluate", str(policy), "--backend", "plant", "--task", "global", "--reference", "skew",
                 "--out", str(tmp_path / "evaluate"), "--json"]) == 0  # fmt: skip
    evaluated = json.loads(capsys.readouterr().out)

    plant_step = tracking(sim_expert["rollouts"]["plant"])
    assert tracking(table["plant"]["step"]) == plant_step
    assert tracking(student["plant"]) == plant_step
    plant_skew = tracking(sim_expert["rollouts"]["plant_skew"])
    assert tracking(table["plant"]["skew"]) == plant_skew
    assert tracking(evaluated) == plant_skew
    assert plant_step != plant_skew  # two references, two numbers: the comparison can fail
    for reference in ("step", "skew"):  # and on the model
        assert tracking(table["model"][reference]) == tracking(sim_expert["rollouts"][reference])
    assert tracking(student["model"]) == tracking(sim_expert["rollouts"]["step"])


@pytest.mark.parametrize(("profile", "phase"), [("quick", 500), ("thesis", 1000)])
def test_every_arm_that_learns_its_actor_gets_past_its_critic_only_phase(tmp_path, profile, phase):
    """The quick profile's beyond trials are 5 episodes × 200 steps = 1,000 steps: a 1,000-step
    critic-only phase left mpc_residual (and the critic-pretrained arms) without one actor
    update. The phase is now half such a budget; mpc_alone alone stays critic-only throughout."""
    from tdcr.envs.tasks import EPISODE_STEPS
    from tdcr.experiments.profiles import PROFILES

    budget = PROFILES[profile].beyond_episodes * EPISODE_STEPS
    students = [str(tmp_path / f"s{k}.pt") for k in range(2)]
    arms = beyond_arms(students, [str(tmp_path / "demos.parquet")], students[0], None, "mpc.json", budget)
    phases = {name: arm.warm.critic_only_steps for name, arm in arms.items() if arm.warm.critic_only_steps}
    assert phases.pop("mpc_alone") == budget
    assert phases == dict.fromkeys(
        ["critic_pretrained", "prior_regularised_critic", "prior_regularised_strong", "mpc_residual"], phase
    )
    assert arms["mpc_alone"].guide == arms["mpc_residual"].guide == ("mpc.json",)
