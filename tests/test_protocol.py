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
    np.testing.assert_allclose(commands, grid_commands(ExpertConfig(), 8.0))
    assert np.abs(commands).max() == pytest.approx(4.0)  # ±50 % of the 8 mm limit
