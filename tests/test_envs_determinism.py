"""The observation's frame order over several steps (by hand), the randomised backend's
reproducibility from its seed, and seeded resets of the twin env (Gymnasium's contract)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import ScriptedPlant
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from tdcr.envs import ENV_ID, LocalTask, NarxBackend, PlantBackend, RandomisedNarxBackend, ReachEnv
from tdcr.plant import PlantError
from tdcr.plant.bench import BenchPlant
from tdcr.policies.setup import RunSpec, make_backend
from tdcr.sysid.synthetic import linear_narx

GOAL_MM = np.array([35.0, -17.5, -185.0])
GOAL = np.array([(35 + 70) / 140, (-17.5 + 70) / 140, (-185 + 200) / 40])  # normalised
REST = np.array([0.5, 0.5, 0.5])


def frame(position: np.ndarray, action) -> np.ndarray:
    """Thesis eq. 3.5 in normalised units: position, previous action, unit vector, distance."""
    offset = GOAL - position
    distance = np.linalg.norm(offset)
    return np.concatenate([position, action, offset / distance, [distance]])


def test_frames_are_stacked_newest_first_and_shift_by_one_per_step():
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL_MM))
    env.reset(seed=0)
    actions = [np.array([0.5, -0.25]), np.array([-1.0, 1.0]), np.array([0.0, 0.0])]
    # Linear model: y[t+1] = 0.7·y[t] + 0.3·(u_A, u_B, 0.5) with u normalised: (a + 1) / 2.
    positions, position = [], REST
    for action in actions:
        position = 0.7 * position + 0.3 * np.array([(action[0] + 1) / 2, (action[1] + 1) / 2, 0.5])
        positions.append(position)
    np.testing.assert_allclose(positions[1], [0.4025, 0.62375, 0.5])  # by hand: 0.7·0.575 + 0, ...
    stacks = [env.step(action)[0].reshape(10, 9) for action in actions]
    reset_frame = frame(REST, [0.0, 0.0])
    for k, stack in enumerate(stacks):  # after step k+1: frames k+1..1 newest first, then resets
        for age in range(k + 1):
            step = k - age
            np.testing.assert_allclose(stack[age], frame(positions[step], actions[step]), rtol=1e-6)
        for age in range(k + 1, 10):
            np.testing.assert_allclose(stack[age], reset_frame, rtol=1e-6)


def randomised_trace(seed: int, episodes: int = 6) -> tuple[list, np.ndarray]:
    """The draws (model, delay, gain) and positions of a few episodes under fixed commands."""
    members = [NarxBackend(linear_narx(0.7)), NarxBackend(linear_narx(0.4))]
    backend = RandomisedNarxBackend(members, 2, 0.1, np.random.default_rng(seed))
    commands = np.array([[4.0, -2.0], [8.0, 8.0], [-6.0, 1.0], [0.0, 0.0], [2.0, -8.0]])
    draws, positions = [], []
    for _ in range(episodes):
        positions.append(backend.reset(np.array([1.0, 1.0])).position_mm)
        draws.append((members.index(backend.member), backend.member.action_delay_steps, backend.gain))
        positions += [backend.step(command).position_mm for command in commands]
    return draws, np.array(positions)


def test_the_randomised_backend_repeats_from_its_seed_bit_for_bit():
    draws, positions = randomised_trace(5)
    again_draws, again_positions = randomised_trace(5)
    assert draws == again_draws
    np.testing.assert_array_equal(positions, again_positions)
    other_draws, other_positions = randomised_trace(6)
    assert other_draws != draws and not np.array_equal(other_positions, positions)
    assert len({d[0] for d in draws}) == 2 and len({d[1] for d in draws}) > 1  # the draws do vary
    assert all(0.9 <= d[2] <= 1.1 for d in draws)


def test_a_run_spec_seeds_the_randomised_backend(tmp_path):
    paths = [str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]
    linear_narx(0.7).save(paths[0])
    linear_narx(0.4).save(paths[1])

    def gains(seed: int) -> list[float]:
        spec = RunSpec(
            model_path=paths[0], ensemble_paths=(paths[1],), randomise_gain=0.1, randomisation_seed=seed
        )
        backend = make_backend(spec)
        return [(backend.reset(None), backend.gain)[1] for _ in range(5)]

    assert gains(3) == gains(3) and gains(3) != gains(4)


ACTIONS = np.column_stack([np.sin(np.arange(40) / 4), np.cos(np.arange(40) / 5)])
"""A fixed action sequence that bends the tip both ways."""


def twin_rollout(env: gym.Env, seed: int | None) -> tuple[np.ndarray, np.ndarray, list]:
    """Observations and rewards of a reset (seeded or not) and ``ACTIONS``, and the tip positions."""
    observation, info = env.reset(seed=seed)
    observations, rewards, positions = [observation], [], [info["position_mm"]]
    for action in ACTIONS:
        observation, reward, _, _, info = env.step(action)
        observations.append(observation)
        rewards.append(reward)
        positions.append(info["position_mm"])
    return np.array(observations), np.array(rewards), positions


def true_tip_mm(env: gym.Env) -> np.ndarray:
    """The twin's noise-free tip position (behind the safety layer)."""
    return env.unwrapped.backend.plant.plant.tip_position_mm()


def test_the_default_twin_env_by_id_passes_both_checkers():
    gymnasium_check_env(gym.make(ENV_ID).unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(ENV_ID))


def test_a_seeded_reset_of_the_twin_repeats_the_first_episode_bit_for_bit():
    fresh, used = gym.make(ENV_ID), gym.make(ENV_ID)
    first = twin_rollout(fresh, 7)
    twin_rollout(used, 3)  # another seed, then an unseeded episode: the twin moves and remembers
    twin_rollout(used, None)
    again = twin_rollout(used, 7)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(twin_rollout(used, 8)[0], first[0])  # the seed picks the tracker noise


def test_an_unseeded_reset_keeps_the_twins_memory():
    env = gym.make(ENV_ID)
    observation, _ = env.reset(seed=0)
    rest = true_tip_mm(env)
    env.unwrapped.backend.plant.hold(np.full(2, 8.0), 3600.0)  # an hour bent towards +x, +y
    bent_observation, _ = env.reset()
    # Creep: after the hold the tension reset leaves the tip ~6 mm towards the bend (a
    # fresh twin's reset leaves it on the axis), and the observation shows it.
    np.testing.assert_array_less([4.0, 4.0], true_tip_mm(env)[:2] - rest[:2])
    assert np.all(bent_observation[:2] > observation[:2])
    env.reset(seed=0)
    np.testing.assert_array_equal(true_tip_mm(env), rest)


def test_a_seeded_reset_on_a_plant_that_cannot_forget_only_reseeds_the_env():
    assert not BenchPlant.restorable and not ScriptedPlant.restorable
    with pytest.raises(PlantError, match="cannot return to its initial state"):
        ScriptedPlant().restore_initial_state(0)
    plant = ScriptedPlant()
    env = ReachEnv(PlantBackend(plant, action_delay_steps=0), LocalTask(GOAL_MM))
    assert not env.backend.restore_initial_state(0)
    env.reset(seed=0)
    draw = env.np_random.random()
    env.step(np.ones(2))
    env.reset(seed=0)  # the env's generator starts over; the plant is only reset, its count goes on
    assert env.np_random.random() == draw
    assert (plant.resets, plant.steps) == (2, 1)
