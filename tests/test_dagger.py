"""DAgger from MPC on the exactly linear NARX model (tdcr.imitation.dagger)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tdcr.cli import main
from tdcr.control import MpcConfig
from tdcr.envs import GlobalTask, LocalTask, NarxBackend, ReachEnv
from tdcr.imitation.dagger import DaggerConfig, collect_round, train_dagger, with_random_goals
from tdcr.policies.demonstrations import TransitionRecorder
from tdcr.policies.guides import ResidualAction
from tdcr.policies.mpc import controller_for
from tdcr.policies.policy_file import PolicyFile
from tdcr.sac.config import SacConfig, WarmStartConfig
from tdcr.sac.learner import build_model
from tdcr.sac.warm_setup import deployed_policy, initialise
from tdcr.sysid.synthetic import linear_narx

COMMANDS = np.array([[-4.0, -4.0], [0.0, 0.0], [4.0, 4.0]])
POINTS = np.column_stack([70 * COMMANDS / 8, np.full(3, -180.0)])
"""The linear model's steady states for these commands."""
SMALL = DaggerConfig(rounds=1, episodes_per_round=2, episode_steps=12, parallel_envs=2, max_epochs=3)
FAST_MPC = MpcConfig(horizon=4, iterations=2)


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dagger")
    model_path = folder / "linear.npz"
    linear_narx().save(model_path)
    return train_dagger(model_path, folder, SMALL, FAST_MPC, progress=False), folder


def envs(n: int) -> list[ReachEnv]:
    return [
        ReachEnv(NarxBackend(linear_narx()), GlobalTask(COMMANDS, POINTS, episode_steps=10)) for _ in range(n)
    ]


def recorded(beta: float, student):
    """One round of 2 episodes: the labelled transitions."""
    batch = envs(2)
    recorder = TransitionRecorder()
    mpc = controller_for(linear_narx(), batch[0].backend, FAST_MPC)
    collect_round(batch, mpc, student, beta, 2, 0, np.random.default_rng(0), recorder)
    return recorder.demonstrations()


def test_mpc_labels_every_state_and_acts_only_with_probability_beta(dagger_run):
    demos = recorded(1.0, None)
    assert len(demos.action) == 2 * 10
    executed = demos.next_observation[:, 3:5]  # the next frame's previous action
    np.testing.assert_allclose(executed, demos.action, atol=1e-7)  # β = 1: MPC acts
    student = PolicyFile(dagger_run[0].policy)
    demos = recorded(0.0, student)
    executed = demos.next_observation[:, 3:5]
    own = np.stack([student(o) for o in demos.observation])
    np.testing.assert_allclose(executed, own, atol=1e-6)  # β = 0: the student acts
    assert np.abs(executed - demos.action).max() > 1e-3  # ... and the labels stay MPC's


def test_rounds_aggregate_and_record_their_beta(dagger_run):
    run, folder = dagger_run
    summary = json.loads((folder / "dagger.json").read_text())
    per_round = SMALL.episodes_per_round * SMALL.episode_steps
    assert [r["transitions"] for r in summary["rounds"]] == [per_round, 2 * per_round]
    assert [r["beta"] for r in summary["rounds"]] == [1.0, 0.5]
    metadata = PolicyFile(run.policy).metadata
    assert metadata["made_by"] == "DAgger on MPC labels"
    # the teacher's settings as it ran: its weights resolved for the x, y, z model, as in dagger.json
    assert list(metadata["mpc"]["tracking_weights"]) == summary["mpc"]["tracking_weights"] == [1.0, 1.0, 0.2]


def test_the_dagger_policy_warm_starts_sac_and_serves_as_a_residual_guide(dagger_run):
    path = dagger_run[0].policy
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(POINTS[2]))
    model = build_model(env, SacConfig(seed=1), WarmStartConfig())
    initialise(model, WarmStartConfig(), path)  # what `tdcr train --init` does
    saved = torch.load(path, weights_only=True)["state_dict"]
    actor = model.actor.state_dict()
    assert {"mu.weight", "latent_pi.0.weight"} <= saved.keys() <= actor.keys()
    for name, tensor in saved.items():
        torch.testing.assert_close(actor[name], tensor)
    guide = PolicyFile(path)
    warm = WarmStartConfig(guide="residual", residual_scale=0.1)
    residual_env = ResidualAction(ReachEnv(NarxBackend(linear_narx()), LocalTask(POINTS[2])), guide, 0.1)
    agent = build_model(residual_env, SacConfig(seed=2), warm)
    initialise(agent, warm, None)
    observation, _ = residual_env.reset(seed=0)
    np.testing.assert_allclose(
        deployed_policy(agent, warm, guide)(observation), guide(observation), atol=1e-7
    )


def test_random_goals_are_settled_points_within_the_grids_command_range():
    """On the linear model a command c settles at (70 c / 8, -180) mm: every drawn pair is one."""
    commands, points = with_random_goals(
        NarxBackend(linear_narx()), COMMANDS, POINTS, 50, np.random.default_rng(3)
    )
    assert commands.shape == (53, 2) and points.shape == (53, 3)
    np.testing.assert_array_equal(commands[:3], COMMANDS)  # the grid's pairs come first, unchanged
    drawn = commands[3:]
    assert drawn.min() >= -4.0 and drawn.max() <= 4.0 and drawn.std() > 1.5  # spread over the range
    np.testing.assert_allclose(points[3:], np.column_stack([70 * drawn / 8, np.full(50, -180.0)]), atol=1e-6)


def test_refuses_bad_configs():
    with pytest.raises(ValueError, match="beta_decay"):
        DaggerConfig(beta_decay=1.5)
    with pytest.raises(ValueError, match="rounds"):
        DaggerConfig(parallel_envs=0)
    with pytest.raises(ValueError, match="goal_commands"):
        DaggerConfig(goal_commands=-1)


@pytest.mark.slow
def test_cli_trains_and_compares_the_dagger_student(tmp_path, capsys, dagger_run):
    model_path = tmp_path / "linear.npz"
    linear_narx().save(model_path)
    other = tmp_path / "student.pt"  # any policy file to compare with
    other.write_bytes(dagger_run[0].policy.read_bytes())
    out = tmp_path / "run"
    args = ["mpc", "dagger", "--model", str(model_path), "--rounds", "0", "--episodes", "1", "--steps", "5"]
    args += ["--horizon", "3", "--max-epochs", "1", "--no-plant", "--compare", str(other), "--out", str(out)]
    assert main([*args, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["comparison"]) == {"dagger", other.stem}
    step = payload["comparison"]["dagger"]["model"]["step"]
    assert step["compute_median_ms"] > 0 and np.isfinite(step["steady_state_error_mm"])
    assert (out / "dagger.pt").exists() and (out / "comparison.json").exists()
    PolicyFile(out / "dagger.pt")  # loads


def test_the_cli_defaults_are_the_configs():
    from tdcr.imitation.cli import dagger

    defaults = {option.name: option.default for option in dagger.params}
    config = DaggerConfig()
    assert defaults["goal_commands"] == config.goal_commands
    assert (defaults["rounds"], defaults["episodes"], defaults["steps"], defaults["max_epochs"]) == (
        config.rounds,
        config.episodes_per_round,
        config.episode_steps,
        config.max_epochs,
    )
