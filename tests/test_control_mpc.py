"""MPC on NARX models whose behaviour is known exactly (tdcr.control.mpc)."""

from __future__ import annotations

import json
from dataclasses import replace
from itertools import count

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr.cli import main
from tdcr.control import MpcConfig, MpcController
from tdcr.control.frames import FrameLayout
from tdcr.control.mpc import sequence_from_increments, smooth_goal_velocity
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.envs.evaluation import rollout
from tdcr.plant import endoscope_channels
from tdcr.sysid.narx import NarxModel, NarxStructure, NarxWeights
from tdcr.sysid.synthetic import linear_narx

LIMIT = 8.0
REACHABLE_COMMAND = np.array([3.0, -2.0])
"""The linear model settles at (70·3/8, 70·(−2)/8, −180) = (26.25, −17.5, −180) mm for it."""
FLOAT32_MM = 140 * 2.0**-23
"""Resolution of a float32-normalised observation over the 140 mm workspace (1.7e-5 mm)."""
FRAME_SIZE = FrameLayout.of(endoscope_channels()).size
"""The endoscope's frame: position 3, previous action 2, direction 3, distance 1."""


def random_relu_narx(seed: int) -> NarxModel:
    """A nonlinear NARX (3 delays, 8 ReLU units) with the linear model's normalisation."""
    structure = NarxStructure(
        input_delays=(1, 2, 3), feedback_delays=(1, 2, 3), hidden=8, n_inputs=2, n_outputs=3
    )
    base = linear_narx()
    weights = NarxWeights.initial(structure, np.random.default_rng(seed))
    weights.w1 *= 0.3  # keep the feedback loop stable
    return NarxModel(structure, base.normaliser, weights, base.metadata)


def biased(model: NarxModel, bias: np.ndarray) -> NarxModel:
    """The same model with a constant added to its (normalised) outputs before feedback."""
    w = model.weights
    return NarxModel(
        model.structure, model.normaliser, NarxWeights(w.w1, w.b1, w.w2, w.b2 + bias), model.metadata
    )


def run_episode(controller, plant_model: NarxModel, goal_mm: np.ndarray, steps: int) -> tuple[list, list]:
    env = ReachEnv(NarxBackend(plant_model), LocalTask(goal_mm))
    observation, _ = env.reset(seed=0)
    errors, actions = [], []
    for _ in range(steps):
        action = controller(observation)
        observation, _, _, _, info = env.step(action)
        errors.append(info["error_mm"])
        actions.append(action)
    return errors, actions


def test_frame_layout_matches_the_env():
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([0.0, 0.0, -180.0])))
    assert MpcController(linear_narx()).layout == env.layout and FRAME_SIZE == 9


def test_reaches_a_reachable_goal_to_near_zero_error():
    model = linear_narx()
    goal = np.array([70 * 3 / 8, 70 * -2 / 8, -180.0])
    controller = MpcController(model, MpcConfig(horizon=15))
    errors, actions = run_episode(controller, model, goal, 200)
    # The model is the plant, the goal is its steady state at (3, −2) mm: the minimum cost is
    # 0 there; what is left is the float32 rounding of the observation (≈ 2e-5 mm per axis).
    assert max(errors[-40:]) < 100 * FLOAT32_MM
    np.testing.assert_allclose(actions[-1] * LIMIT, REACHABLE_COMMAND, atol=1e-3)
    assert controller.stats.overruns == 0 and controller.stats.failures == 0


def test_offset_free_tracking_removes_a_constant_plant_bias():
    model = linear_narx()
    bias = np.array([0.006, -0.003, 0.0])  # normalised, per step: the plant settles 0.02·span off
    plant = biased(model, bias)
    offset_mm = bias / 0.3 * (model.normaliser.y_max - model.normaliser.y_min)  # b / (1 − pole)
    goal = np.array([70 * 3 / 8, 70 * -2 / 8, -180.0])
    with_estimate, _ = run_episode(MpcController(model, MpcConfig(horizon=15)), plant, goal, 400)
    without, _ = run_episode(
        MpcController(model, MpcConfig(horizon=15, disturbance_gain=0.0)), plant, goal, 400
    )
    assert np.mean(with_estimate[-40:]) < 100 * FLOAT32_MM
    # Without the estimate the controller trusts the model's prediction; the error stays of
    # the order of the plant's static offset (3.2 mm here).
    assert np.mean(without[-40:]) > 0.3 * np.linalg.norm(offset_mm)


def test_smooth_goal_velocity_is_the_last_change_of_a_smoothly_moving_goal_only():
    """Goals newest first: a ramp of 0.3 mm a step gives its step; a jump from a held goal, a
    held goal, one that wanders by float32 rounding (1e-5 mm) and a ramp that just stopped
    give 0; one whose change changed by 5 % is smooth."""
    v = np.array([0.3, -0.1, 0.0])
    goals = np.array(
        [
            [2 * v, v, 0 * v],  # ramp
            [[5.0, 0, 0], [0, 0, 0], [0, 0, 0]],  # jump
            [v, v, v],  # held
            [v + 2e-5, v + 1e-5, v],  # held, read back from float32 frames
            [2 * v, 2 * v, v],  # stopped
            [2.05 * v, v, 0 * v],  # the change grew by 5 %
        ]
    )
    velocity = smooth_goal_velocity(goals)
    np.testing.assert_allclose(velocity, [v, 0 * v, 0 * v, 0 * v, 0 * v, 1.05 * v], atol=1e-12)
    np.testing.assert_array_equal(smooth_goal_velocity(goals[:, :2]), np.zeros((6, 3)))


def test_goal_extrapolation_follows_a_ramp_without_the_lag():
    """On the exact linear model, a goal ramping x by 0.3 mm a step. The env scores the tip
    after step k against the goal of step k + 1 (its reward's pairing): carrying the goal's
    velocity over the horizon (20 steps), MPC puts the tip there once the ramp runs (steps
    40–100) to the observation's float32 rounding; holding the goal over the horizon, it trails
    by more than a step of the ramp. Both settle on the goal after the ramp stops."""
    model = linear_narx()
    ramp = np.minimum(np.arange(160), 100) * 0.3
    reference = np.column_stack([ramp, np.zeros(160), np.full(160, -180.0)])
    trails = {}
    for ahead in (0, 20):
        controller = MpcController(model, MpcConfig(horizon=20, goal_extrapolation_steps=ahead))
        result = rollout(controller, NarxBackend(model), reference)
        trails[ahead] = np.linalg.norm(result.tip_mm[:-1] - reference[1:], axis=1)
        assert result.errors_mm[-10:].max() < 100 * FLOAT32_MM
    assert trails[0][40:100].min() > 0.3
    assert trails[20][40:100].max() < 100 * FLOAT32_MM


def test_goal_extrapolation_leaves_a_held_goal_exactly_alone():
    """A fixed goal (the local task), read back from float32 frames: the same actions, bit for
    bit, with and without extrapolation."""
    model = random_relu_narx(1)
    goal = np.array([70 * 3 / 8, 70 * -2 / 8, -180.0])
    actions = [
        run_episode(MpcController(model, MpcConfig(horizon=10, goal_extrapolation_steps=n)), model, goal, 60)[
            1
        ]
        for n in (0, 20)
    ]
    assert np.array_equal(np.array(actions[0]), np.array(actions[1]))


def random_observation(rng: np.random.Generator, frames: int = 10) -> np.ndarray:
    position = rng.uniform(-0.2, 1.2, (frames, 3))
    action = rng.uniform(-1, 1, (frames, 2))
    direction = rng.normal(size=(frames, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    distance = rng.uniform(0, 1.5, (frames, 1))
    return np.hstack([position, action, direction, distance]).astype(np.float32).ravel()


def assert_feasible(controller: MpcController, previous: np.ndarray, action: np.ndarray) -> None:
    plan = controller.plan_mm[0]
    steps = np.abs(np.diff(np.vstack([previous * LIMIT, plan]), axis=0))
    assert np.all(np.abs(plan) <= LIMIT) and np.all(np.abs(action) <= 1.0)
    assert np.all(steps <= controller.config.max_step_mm)
    assert abs(action * LIMIT - plan[0]).max() < 1e-5
    assert np.all(np.abs(action * LIMIT - previous * LIMIT) <= controller.config.max_step_mm)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rate=st.sampled_from([0.5, 2.0, 16.0]), delay=st.sampled_from([0, 1]))
def test_bounds_and_rate_limit_hold_for_any_goal_and_history(seed, rate, delay):
    rng = np.random.default_rng(seed)
    config = MpcConfig(horizon=8, max_step_mm=rate, iterations=3, action_delay_steps=delay)
    controller = MpcController(random_relu_narx(seed % 7), config)
    observation = random_observation(rng)
    for _ in range(3):  # a fresh history, then two continuations (warm starts)
        previous = observation.reshape(-1, FRAME_SIZE)[0, 3:5].astype(float)
        action = controller(observation)
        assert_feasible(controller, previous, action)
        frames = observation.reshape(-1, FRAME_SIZE)
        new = random_observation(rng, 1).reshape(1, FRAME_SIZE)
        new[0, 3:5] = action
        observation = np.vstack([new, frames[:-1]]).ravel()


def test_sequence_from_increments_never_exceeds_bounds_or_rate():
    rng = np.random.default_rng(0)
    commands = sequence_from_increments(rng.uniform(-8, 8, (50, 2)), rng.normal(0, 20, (50, 30, 2)), 8.0, 1.5)
    assert np.all(np.abs(commands) <= 8.0)
    assert np.all(np.abs(np.diff(commands, axis=1)) <= 1.5 + 1e-12)


def test_an_over_budget_solve_applies_the_shifted_warm_start_and_is_counted():
    model = linear_narx()
    controller = MpcController(model, MpcConfig(horizon=10))
    env = ReachEnv(NarxBackend(model), LocalTask(np.array([40.0, 30.0, -180.0])))
    observation, _ = env.reset(seed=0)
    observation, *_ = env.step(controller(observation))
    plan = controller.plan_mm[0].copy()
    ticks = count()
    late = replace(controller.config, budget_s=0.5)
    controller.config, controller.clock = late, lambda: float(next(ticks))  # every reading 1 s later
    action = controller(observation)
    assert controller.stats.overruns == 1
    np.testing.assert_allclose(action * LIMIT, plan[1], atol=1e-5)  # the shifted solution's first step


def test_a_numerical_failure_holds_the_command_and_never_raises():
    model = linear_narx()
    w = model.weights
    broken = NarxModel(
        model.structure, model.normaliser, NarxWeights(w.w1 * 1e308, w.b1, w.w2, w.b2), model.metadata
    )
    controller = MpcController(broken, MpcConfig(horizon=5))
    observation = random_observation(np.random.default_rng(1))
    action = controller(observation)
    assert controller.stats.failures == 1
    np.testing.assert_array_equal(action, observation[3:5])


def test_batched_control_equals_one_controller_per_env():
    model = random_relu_narx(3)
    rng = np.random.default_rng(5)
    observations = np.stack([random_observation(rng) for _ in range(4)])
    batched = MpcController(model, MpcConfig(horizon=6)).act_batch(observations)
    single = [MpcController(model, MpcConfig(horizon=6))(o) for o in observations]
    np.testing.assert_allclose(batched, np.array(single), atol=1e-6)


def test_refuses_bad_configs_and_observations():
    with pytest.raises(ValueError, match="action_delay_steps"):
        MpcConfig(action_delay_steps=2)
    with pytest.raises(ValueError, match="horizon"):
        MpcConfig(horizon=0)
    with pytest.raises(ValueError, match="goal_extrapolation_steps"):
        MpcConfig(goal_extrapolation_steps=-1)
    controller = MpcController(random_relu_narx(0))
    with pytest.raises(ValueError, match="frames"):
        controller(np.zeros(2 * FRAME_SIZE, dtype=np.float32))


@pytest.mark.slow
def test_cli_evaluates_mpc_on_the_protocol(tmp_path, capsys):
    model_path = tmp_path / "linear.npz"
    linear_narx().save(model_path)
    out = tmp_path / "mpc"
    args = ["mpc", "evaluate", "--model", str(model_path), "--horizon", "4", "--reference", "skew"]
    args += ["--out", str(out)]
    assert main([*args, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    # The linear model's grid points lie in the plane z = −180 mm and x, y are linear in the
    # commands, so every evaluation goal (a blend of two points) is reachable: error → 0.
    assert payload["skew"]["steady_state_error_mm"] < 1e-3
    assert payload["skew"]["max_rate_mm"] <= 2.0 and payload["skew"]["max_command_mm"] <= 8.0
    saved = json.loads((out / "mpc.json").read_text())
    assert saved["config"]["horizon"] == 4 and (out / "mpc_model_skew.png").exists()
    assert main(args) == 2  # results are not overwritten without --force
    assert "--force" in capsys.readouterr().err
