"""SAC on the model: learning, policy files, warm starts, schedules, kill-and-resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import PROCESS_HANG_S, wait_for_event
from stable_baselines3.common.monitor import Monitor

from tdcr.envs import ENV_ID, LocalTask, NarxBackend, ReachEnv
from tdcr.envs.evaluation import goal_evaluator
from tdcr.policies.policy_file import PolicyFile, PolicyFileError, save_actor_of, warm_start
from tdcr.sac.callbacks import evaluation_schedule
from tdcr.sac.config import SacConfig, SacRun
from tdcr.sac.learner import TdcrSAC, train_sac
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -180.0])


def local_env():
    return Monitor(gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(GOAL)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tiny_sac_run_reduces_the_error_on_an_easy_goal(tmp_path, seed):
    evaluator = goal_evaluator(NarxBackend(linear_narx()), GOAL)
    run = SacRun(SacConfig(seed=seed), 1000, [0, 1000])
    result = train_sac(local_env(), evaluator, run, tmp_path / "run", checkpoint_every=0)
    before, after = (e["score_mm"] for e in result.state.evaluations)
    assert after < 0.8 * before
    for name in ("run.json", "evaluations.csv", "policy.pt", "model.zip", "result.json"):
        assert (tmp_path / "run" / name).exists()
    assert json.loads((tmp_path / "run" / "run.json").read_text())["sac"]["net_arch"] == [64, 64]


def test_policy_file_reproduces_the_deterministic_action(tmp_path):
    model = TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=4).sb3_kwargs())
    path = save_actor_of(model, tmp_path / "policy.pt", {"made_by": "test"})
    policy = PolicyFile(path)
    observation = model.observation_space.sample()
    np.testing.assert_allclose(
        policy(observation), model.predict(observation, deterministic=True)[0], atol=1e-6
    )
    assert policy.metadata == {"made_by": "test"}


def test_warm_start_copies_the_actor_and_leaves_the_critics_alone(tmp_path):
    source = TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=5).sb3_kwargs())
    path = save_actor_of(source, tmp_path / "policy.pt")
    target = TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=6).sb3_kwargs())
    fresh = TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=6).sb3_kwargs())
    warm_start(target, path)
    for name, tensor in source.actor.state_dict().items():
        assert torch.equal(target.actor.state_dict()[name], tensor)
    for name, tensor in fresh.critic.state_dict().items():
        assert torch.equal(target.critic.state_dict()[name], tensor)
    assert torch.equal(target.log_ent_coef, fresh.log_ent_coef)


def test_policy_for_another_observation_size_is_refused(tmp_path):
    small = TdcrSAC(
        "MlpPolicy",
        Monitor(ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL), history=3)),
        **SacConfig().sb3_kwargs(),
    )
    path = save_actor_of(small, tmp_path / "small.pt")
    target = TdcrSAC("MlpPolicy", local_env(), **SacConfig().sb3_kwargs())
    with pytest.raises(PolicyFileError, match="observations of size 27, the environment gives 90"):
        warm_start(target, path)


def test_garbage_policy_file_is_refused(tmp_path):
    path = tmp_path / "bad.pt"
    path.write_bytes(b"not a policy")
    with pytest.raises(PolicyFileError, match=r"bad\.pt"):
        PolicyFile(path)


def test_evaluation_schedule_is_denser_early_and_on_episode_ends():
    schedule = evaluation_schedule(60_000, 13)
    assert schedule[0] == 0 and schedule[-1] == 60_000 and len(schedule) == 13
    assert all(step % 200 == 0 for step in schedule)
    gaps = np.diff(schedule)
    assert gaps[0] < gaps[-1]
    assert sum(step <= 15_000 for step in schedule) >= 6  # half of them in the first quarter
    assert evaluation_schedule(1200, 3, early=1.0) == [0, 600, 1200]


@pytest.mark.parametrize("warmup", [False, True])
def test_policy_warmup_acts_with_the_policy_before_learning_starts(warmup):
    model = TdcrSAC(
        "MlpPolicy", local_env(), **SacConfig(seed=0, learning_starts=100, policy_warmup=warmup).sb3_kwargs()
    )
    with torch.no_grad():  # a policy that always pushes both tendons to +limit
        model.actor.mu.bias.fill_(5.0)
        model.actor.log_std.bias.fill_(-10.0)
    model._last_obs = model.env.reset()
    actions = np.array([model._sample_action(learning_starts=100)[0][0] for _ in range(30)])
    if warmup:
        assert np.all(actions > 0.99)
    else:  # uniform random exploration, as SB2/SB3 do before learning_starts
        assert actions.min() < 0 < actions.max()


@pytest.mark.slow
def test_killed_training_resumes_from_its_checkpoint(tmp_path):
    model_path = tmp_path / "linear.npz"
    linear_narx().save(model_path)
    out = tmp_path / "run"
    command = [
        sys.executable,
        "-m",
        "tdcr.cli",
        "train",
        "--model",
        str(model_path),
        "--goal",
        "35",
        "-17.5",
        "-180",
        "--steps",
        "2000",
        "--evaluations",
        "6",
        "--eval-early",
        "1",
        "--checkpoint-every",
        "400",
        "--out",
        str(out),
        "--json",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = out / "checkpoint" / "state.json"
    wait_for_event(lambda: state.exists() and json.loads(state.read_text())["num_timesteps"] >= 800, process)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    saved = json.loads(state.read_text())
    assert 800 <= saved["num_timesteps"] < 2000
    assert not (out / "policy.pt").exists()
    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=PROCESS_HANG_S)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["num_timesteps"] == 2000
    steps = [e["step"] for e in result["evaluations"]]
    assert steps == sorted(set(steps)) and steps[0] == 0 and steps[-1] == 2000
    before_kill = [e["step"] for e in saved["evaluations"]]
    assert steps[: len(before_kill)] == before_kill


def test_rng_states_round_trip_through_a_weights_only_file(tmp_path):
    from tdcr.sac.checkpoint import restore_rng_states, rng_states

    np.random.seed(3)
    np.random.normal()  # leaves a cached Gaussian in NumPy's state
    torch.save(rng_states(), tmp_path / "rng.pt")
    expected = np.random.rand(3), np.random.normal(), torch.rand(2)
    restore_rng_states(torch.load(tmp_path / "rng.pt", weights_only=True))
    assert np.array_equal(expected[0], np.random.rand(3))
    assert expected[1] == np.random.normal()
    assert torch.equal(expected[2], torch.rand(2))


def test_a_finished_run_is_not_overwritten(tmp_path):
    evaluator = goal_evaluator(NarxBackend(linear_narx()), GOAL)
    run = SacRun(SacConfig(seed=0), 120, [0, 120])
    train_sac(local_env(), evaluator, run, tmp_path / "run", checkpoint_every=0)
    stamp = (tmp_path / "run" / "model.zip").stat().st_mtime
    with pytest.raises(FileExistsError, match="--resume"):
        train_sac(local_env(), evaluator, run, tmp_path / "run", checkpoint_every=0)
    assert (tmp_path / "run" / "model.zip").stat().st_mtime == stamp
