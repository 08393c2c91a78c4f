"""The reaching environment: checkers, observation layout, reward, truncation, delays, dropouts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import ScriptedPlant, TensionPlant
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from tdcr.envs import ENV_ID, GlobalTask, LocalTask, NarxBackend, PlantBackend, ReachEnv, TrackerLostError
from tdcr.plant import MujocoTwin
from tdcr.plant.safety import SafePlant, SafetyConfig
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -185.0])


def model_env(**kwargs) -> ReachEnv:
    return ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL), **kwargs)


def test_model_env_passes_both_checkers():
    gymnasium_check_env(model_env())
    sb3_check_env(model_env())


def test_plant_env_passes_both_checkers():
    # Gymnasium's checker demands identical observations after two resets with the same
    # seed: a seeded reset returns the twin to its initial state (a bench could not).
    gymnasium_check_env(ReachEnv(PlantBackend(MujocoTwin()), LocalTask(GOAL)), skip_render_check=True)
    sb3_check_env(ReachEnv(PlantBackend(MujocoTwin()), LocalTask(GOAL)))


def test_observation_layout_matches_a_hand_computed_step():
    env = model_env()
    env.reset(seed=0)
    observation, reward, terminated, truncated, info = env.step(np.array([0.5, -0.25]))
    frames = observation.reshape(10, 9)
    # Linear model: from rest (0.5, 0.5, 0.5) with u_norm = (0.75, 0.375): y = 0.7·0.5 + 0.3·u.
    position = np.array([0.7 * 0.5 + 0.3 * 0.75, 0.7 * 0.5 + 0.3 * 0.375, 0.5])
    goal = np.array([(35 + 70) / 140, (-17.5 + 70) / 140, (-185 + 200) / 40])
    distance = np.linalg.norm(goal - position)
    expected = np.concatenate([position, [0.5, -0.25], (goal - position) / distance, [distance]])
    np.testing.assert_allclose(frames[0], expected, rtol=1e-6)
    rest = np.array([0.5, 0.5, 0.5])
    rest_distance = np.linalg.norm(goal - rest)
    expected_rest = np.concatenate([rest, [0, 0], (goal - rest) / rest_distance, [rest_distance]])
    for k in range(1, 10):  # older frames: copies of the reset frame
        np.testing.assert_allclose(frames[k], expected_rest, rtol=1e-6)
    assert reward == pytest.approx(-distance, rel=1e-6)
    np.testing.assert_allclose(info["position_mm"], [-70 + 140 * position[0], -70 + 140 * position[1], -180])
    assert info["error_mm"] == pytest.approx(np.linalg.norm(info["position_mm"] - GOAL))
    assert not terminated and not truncated


def test_reward_weights_drop_an_axis():
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL, reward_weights=[1.0, 0.0, 1.0]))
    env.reset(seed=0)
    _, reward, *_ = env.step(np.zeros(2))
    assert reward == pytest.approx(-np.hypot(0.5 - 0.75, 0.5 - 0.375), rel=1e-6)


def test_registered_env_truncates_at_200_steps_and_never_terminates():
    env = gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(GOAL))
    env.reset(seed=0)
    for step in range(1, 201):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (step == 200)


def test_same_seed_same_episode():
    def episode(seed):
        commands = np.array([[a, b] for a in (-4.0, 0.0, 4.0) for b in (-4.0, 0.0, 4.0)])
        positions = np.column_stack([commands * 70 / 8, np.full(9, -180.0)])
        env = ReachEnv(NarxBackend(linear_narx()), GlobalTask(commands, positions))
        observation, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        trace = [observation]
        for _ in range(20):
            trace.append(env.step(env.action_space.sample())[0])
        return np.array(trace)

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))


def test_shaping_penalises_motion_and_actuation():
    plain, shaped = model_env(), model_env(motion_penalty=1.0, action_penalty=1.0)
    for env in (plain, shaped):
        env.reset(seed=0)
    action = np.array([1.0, -1.0])
    difference = plain.step(action)[1] - shaped.step(action)[1]
    assert difference == pytest.approx(np.hypot(0.3 * 0.5, 0.3 * 0.5) + np.linalg.norm(action), rel=1e-6)


def test_plant_backend_sends_each_action_one_step_late():
    plant = ScriptedPlant()
    env = ReachEnv(PlantBackend(plant, action_delay_steps=1), LocalTask(GOAL))
    env.reset(seed=0)
    actions = [np.array([0.5, 0.0]), np.array([0.0, 0.25]), np.array([-1.0, 1.0])]
    for action in actions:
        env.step(action)
    np.testing.assert_allclose(plant.sent, [[0, 0], [4, 0], [0, 2]])


def test_invalid_readings_are_extrapolated_with_the_recurrence():
    plant = ScriptedPlant(invalid_steps={4})
    backend = PlantBackend(plant, action_delay_steps=0)
    env = ReachEnv(backend, LocalTask(GOAL))
    env.reset(seed=0)
    infos = [env.step(np.array([k / 8, 0.0]))[4] for k in range(1, 5)]
    x = [info["position_mm"][0] for info in infos]
    # Ramp 5, 10, 15 mm measured; the 4th is invalid: 2.5·15 − 2·10 + 0.5·5 = 20.
    assert x == pytest.approx([5.0, 10.0, 15.0, 20.0])
    assert [info["measured"] for info in infos] == [True, True, True, False]


def test_valid_only_mode_waits_for_a_valid_reading():
    plant = ScriptedPlant(invalid_steps={2, 3})
    env = ReachEnv(PlantBackend(plant, invalid_mode="valid_only", action_delay_steps=0), LocalTask(GOAL))
    env.reset(seed=0)
    env.step(np.array([0.25, 0.0]))
    info = env.step(np.array([0.5, 0.0]))[4]
    assert info["skipped_readings"] == 2 and info["measured"]
    assert plant.steps == 4  # one plant sample per step plus the two skipped ones
    assert info["position_mm"][0] == pytest.approx(20.0)


def test_a_lost_tracker_stops_the_episode():
    plant = ScriptedPlant(invalid_steps=set(range(2, 100)))
    env = ReachEnv(PlantBackend(plant, action_delay_steps=0, max_invalid_run=5), LocalTask(GOAL))
    env.reset(seed=0)
    with pytest.raises(TrackerLostError, match="5 samples"):
        for _ in range(10):
            env.step(np.zeros(2))


class FakeClock:
    """Wall-clock time that passes only when slept or advanced: pacing without a machine's speed."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)


def test_realtime_mode_paces_at_the_tracker_rate_and_counts_misses(monkeypatch):
    import tdcr.envs.backends as backends

    clock = FakeClock()
    monkeypatch.setattr(backends, "time", clock)
    backend = PlantBackend(ScriptedPlant(), action_delay_steps=0, realtime=True)
    env = ReachEnv(backend, LocalTask(GOAL))
    env.reset(seed=0)
    for _ in range(21):  # an instant plant and policy: every step waits for its 25 ms slot
        env.step(np.zeros(2))
    assert clock.now == pytest.approx(20 * 0.025)
    assert backend.deadline_misses == 0
    slow = PlantBackend(ScriptedPlant(), action_delay_steps=0, realtime=True)
    env = ReachEnv(slow, LocalTask(GOAL))
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(2))
        clock.now += 0.06  # the "policy" takes longer than two tracker periods
    assert slow.deadline_misses == 4  # every step after the first starts after its slot


def tension_stop_env(max_episode_steps: int = 200) -> gym.Env:
    """A plant env that stops safely whenever |command| > 6.75 mm (0.15 + 0.2·6.75 = 1.5 N)."""
    plant = SafePlant(TensionPlant(), SafetyConfig(tension_limit_n=1.5))
    backend = PlantBackend(plant, action_delay_steps=0)
    return gym.make(ENV_ID, backend=backend, task=LocalTask(GOAL), max_episode_steps=max_episode_steps)


def test_a_safe_stop_in_mid_episode_ends_it_at_the_reading_that_caused_it():
    env = tension_stop_env()
    env.reset(seed=0)
    plant = env.unwrapped.backend.plant.plant
    *_, truncated, info = env.step(np.array([0.5, 0.0]))  # 4 mm: 0.95 N
    assert not truncated and info["safe_stop"] is None
    observation, _, terminated, truncated, info = env.step(np.array([1.0, 0.0]))  # 8 mm: 1.75 N
    assert truncated and not terminated and info["safe_stop"] == "tension_stop"
    assert plant.resets == 2  # the episode's reset and the safe stop
    # The last observation is where the action led (x = 5·8 mm), not the reset's rest (x = 0).
    assert info["position_mm"][0] == pytest.approx(40.0) and info["error_mm"] == pytest.approx(
        np.linalg.norm(np.array([40.0, 0.0, -195.0]) - GOAL)
    )
    assert observation[0] == pytest.approx(1.0)  # x normalised over (-40, 40) mm
    observation, info = env.reset()
    assert info["position_mm"][0] == 0.0 and env.step(np.zeros(2))[3] is False


def test_a_lost_tracker_that_stops_the_plant_ends_the_episode():
    plant = ScriptedPlant(invalid_steps=set(range(2, 100)))
    env = ReachEnv(PlantBackend(SafePlant(plant, SafetyConfig(watchdog_steps=5))), LocalTask(GOAL))
    env.reset(seed=0)
    steps = [env.step(np.zeros(2)) for _ in range(6)]  # readings 2..6 invalid: the 5th stops
    assert [step[3] for step in steps] == [False] * 5 + [True]
    assert steps[-1][4]["safe_stop"] == "watchdog_stop" and not steps[-1][4]["measured"]
    assert plant.resets == 2


def test_no_stored_transition_spans_a_safe_stop():
    """SB3 on a plant that stops safely about every third random action: every transition in
    the replay buffer ends where its own action led (x = 5·8·a_A mm on this plant)."""
    from stable_baselines3 import SAC

    env = tension_stop_env(max_episode_steps=50)
    model = SAC("MlpPolicy", env, learning_starts=10_000, seed=0, device="cpu")
    model.learn(400)
    buffer, n = model.replay_buffer, model.replay_buffer.pos
    safe = env.unwrapped.backend.plant
    stops = safe.interventions["tension_stop"]
    assert n == 400 and stops > 50
    actions = np.clip(buffer.actions[:n, 0], -1, 1)
    commands = 8.0 * actions
    x_next = buffer.next_observations[:n, 0].reshape(n, 10, 9)[:, 0, 0] * 80.0 - 40.0
    np.testing.assert_allclose(x_next, 5.0 * commands[:, 0], atol=1e-4)
    stopped = np.abs(commands).max(axis=1) > 6.75
    assert stopped.sum() == stops
    # Every stop ended its episode, and SB3 stored each end as a time-out (bootstrapped, not
    # terminal): the next transition starts from the reset.
    dones, timeouts = buffer.dones[:n, 0], buffer.timeouts[:n, 0]
    assert np.all(dones[stopped] == 1) and np.array_equal(dones, timeouts)


def test_an_evaluation_rollout_counts_the_safe_stops_it_went_through():
    """Full tendon A every other step: 8 mm > 6.75 mm stops the plant each time (5 of 10)."""
    from tdcr.envs.evaluation import rollout

    plant = SafePlant(TensionPlant(), SafetyConfig(tension_limit_n=1.5))
    backend = PlantBackend(plant, action_delay_steps=0)
    steps = iter(range(10))
    result = rollout(
        lambda _: np.array([float(next(steps) % 2), 0.0]), backend, np.tile(GOAL, (10, 1)), steps_per_goal=10
    )
    assert result.safe_stops == 5 == plant.interventions["tension_stop"]
    assert result.metrics()["safe_stops"] == 5
