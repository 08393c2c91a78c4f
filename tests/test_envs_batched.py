"""The batched model env against ReachEnv, step by step."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecEnv

from tdcr.envs import GlobalTask, LocalTask, NarxBackend, RandomisedNarxBackend, ReachEnv
from tdcr.envs.batched import BatchReachEnv
from tdcr.envs.registration import grid_points
from tdcr.sysid.narx import NarxModel, NarxStructure, NarxWeights, settled_histories, settled_history
from tdcr.sysid.synthetic import linear_narx

ENDOSCOPE_STRUCTURE = NarxStructure(n_inputs=2, n_outputs=3)


def deep_model() -> NarxModel:
    """A thesis-sized NARX (delays 1..10, 20 ReLU units) with random, damped weights."""
    base = linear_narx()
    weights = NarxWeights.initial(ENDOSCOPE_STRUCTURE, np.random.default_rng(3))
    weights.w1[:, 20:] *= 0.2
    return NarxModel(ENDOSCOPE_STRUCTURE, base.normaliser, weights, base.metadata)


def global_task() -> GlobalTask:
    commands = np.array([(a, b) for a in (-4.0, 0.0, 4.0) for b in (-4.0, 0.0, 4.0)])
    positions = np.column_stack([commands * 70 / 8, np.full(9, -180.0)])
    return GlobalTask(commands, positions)


def reference_envs(members, task, n, seed, randomisation_seed, max_delay, gain, **kwargs):
    """N separate ReachEnvs built as the pipeline builds them, seeded seed + i."""
    envs = []
    for i in range(n):
        backends = [NarxBackend(m) for m in members]
        if len(members) > 1 or max_delay or gain:
            backend = RandomisedNarxBackend(
                backends, max_delay, gain, np.random.default_rng(randomisation_seed + i)
            )
        else:
            backend = backends[0]
        env = gym.wrappers.TimeLimit(ReachEnv(backend, copy.deepcopy(task), **kwargs), task.episode_steps)
        envs.append(env)
    return envs


CASES = [
    # members, max delay, gain spread, shaping
    ((linear_narx(),), 0, 0.0, {}),
    ((linear_narx(0.7), linear_narx(0.5), deep_model()), 2, 0.1, {}),
    ((deep_model(),), 0, 0.0, {"motion_penalty": 0.5, "action_penalty": 0.2}),
]


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_batched_env_equals_reach_env_step_by_step(n, case):
    members, max_delay, gain, shaping = CASES[case]
    task = global_task()
    task.episode_steps = 60  # several episodes (auto-reset) in the 150 steps compared
    batched = BatchReachEnv(
        members, task, n, max_delay_steps=max_delay, gain_spread=gain, randomisation_seed=7, **shaping
    )
    batched.seed(11)
    singles = reference_envs(members, task, n, 11, 7, max_delay, gain, **shaping)
    observation = batched.reset()
    expected = np.array([env.reset(seed=11 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_allclose(observation, expected, atol=1e-6)
    rng = np.random.default_rng(case * 10 + n)
    for _ in range(150):
        actions = rng.uniform(-1.3, 1.3, (n, 2))  # beyond the bounds too: both clip
        observation, reward, done, infos = batched.step(actions)
        for i, env in enumerate(singles):
            single_obs, single_reward, terminated, truncated, _ = env.step(actions[i])
            assert not terminated
            assert done[i] == truncated
            if truncated:
                np.testing.assert_allclose(infos[i]["terminal_observation"], single_obs, atol=1e-6)
                assert infos[i]["TimeLimit.truncated"]
                single_obs, _ = env.reset()
            np.testing.assert_allclose(observation[i], single_obs, atol=1e-6)
            assert reward[i] == pytest.approx(single_reward, abs=1e-6)


def test_batched_env_with_four_actions_equals_four_reach_envs():
    """A 4-motor model (its 2⁴ grid as the global task, randomised delay and gain): the same
    observations (110 values) and rewards as 4 ReachEnvs built and seeded alike."""
    four = linear_narx(gain=np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 1.0, 0.0, 0.5], [0.2, 0.2, 0.2, 0.2]]))
    commands, positions = grid_points(NarxBackend(four), 2, 0.5)
    task = GlobalTask(commands, positions, episode_steps=40)
    batched = BatchReachEnv([four], task, 4, max_delay_steps=1, gain_spread=0.1, randomisation_seed=2)
    assert batched.action_space.shape == (4,) and batched.observation_space.shape == (110,)
    batched.seed(5)
    singles = reference_envs([four], task, 4, 5, 2, 1, 0.1)
    observation = batched.reset()
    expected = np.array([env.reset(seed=5 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_allclose(observation, expected, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(100):
        actions = rng.uniform(-1.2, 1.2, (4, 4))
        observation, reward, done, _ = batched.step(actions)
        for i, env in enumerate(singles):
            single_obs, single_reward, _, truncated, _ = env.step(actions[i])
            assert done[i] == truncated
            if truncated:
                single_obs, _ = env.reset()
            np.testing.assert_allclose(observation[i], single_obs, atol=1e-6)
            assert reward[i] == pytest.approx(single_reward, abs=1e-6)


def test_batched_env_is_a_vec_env_with_the_reach_spaces():
    env = BatchReachEnv([linear_narx()], LocalTask(np.array([35.0, 0.0, -180.0])), 5)
    single = ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([35.0, 0.0, -180.0])))
    assert isinstance(env, VecEnv)
    assert env.observation_space == single.observation_space
    assert env.action_space == single.action_space
    assert env.reset().shape == (5, 90)


def test_batched_env_refuses_bad_actions_and_sends_nothing():
    env = BatchReachEnv([linear_narx()], LocalTask(np.array([35.0, 0.0, -180.0])), 2)
    env.reset()
    before = env._positions.copy()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[0.1, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(env._positions, before)


def test_randomised_draws_cover_members_delays_and_gains():
    members = (linear_narx(0.7), linear_narx(0.5))
    env = BatchReachEnv(members, global_task(), 200, max_delay_steps=2, gain_spread=0.1)
    env.reset()
    assert set(env.member) == {0, 1}
    assert set(env.delay) == {0, 1, 2}
    assert 0.9 <= env.gain.min() < 0.92 and 1.08 < env.gain.max() <= 1.1


def test_settled_histories_equal_the_single_settle():
    model = deep_model()
    commands = np.array([[1.0, -2.0], [4.0, 4.0], [0.0, 0.0]])
    batch_commands, batch_positions = settled_histories(model, commands, 50)
    for k, command in enumerate(commands):
        single_commands, single_positions = settled_history(model, command, 50)
        np.testing.assert_allclose(batch_commands[k], single_commands)
        np.testing.assert_allclose(batch_positions[k], single_positions, atol=1e-12)


def test_batched_env_refuses_a_track_task():
    from tdcr.envs import TrackTask

    with pytest.raises(ValueError, match="local or global"):
        BatchReachEnv([linear_narx()], TrackTask(np.zeros((5, 3))), 2)
