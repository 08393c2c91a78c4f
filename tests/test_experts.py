"""Expert trajectories on an exactly linear model, demos replay, behaviour cloning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.envs.evaluation import goal_evaluator
from tdcr.experts.points import command_grid, points_per_motor
from tdcr.experts.trajectories import ExpertConfig, ExpertSet, generate_experts
from tdcr.imitation.clone import CloneConfig, clone
from tdcr.imitation.expert_replay import replay_experts
from tdcr.policies.demonstrations import Demonstrations
from tdcr.sac.config import SacConfig
from tdcr.sysid.synthetic import linear_narx


def test_optimiser_reaches_the_analytic_optimum_on_a_linear_model():
    # Linear model: x[t] = 0.7 x[t-1] + 0.3 u_A (normalised), so from rest x = 0.5 the goal
    # x_d = 0.9 is reached fastest with full input for 4 steps and an exact landing on the
    # 5th; the optimal cost is Σ (0.9 − x_t) over those 4 steps (y, z stay on target).
    model = linear_narx()
    config = ExpertConfig(grid=3, extent=1.0, horizon=12, per_pair=1, max_iterations=300, settle_s=2.0)
    experts = generate_experts(model, config, pairs=[(4, 7)])  # centre → (+8, 0) mm
    goal = experts.points_mm[7]
    goal_x = (goal[0] + 70) / 140
    x, optimum = 0.5, 0.0
    for _ in range(12):
        step = min(1.0, (goal_x - 0.7 * x) / 0.3)
        x = 0.7 * x + 0.3 * step
        optimum += abs(goal_x - x)
    assert experts.tracking_cost[0] == pytest.approx(optimum, abs=2e-3)
    np.testing.assert_allclose(experts.inputs_mm[0, :4, 0], 8.0, atol=1e-3)  # bang at the bound
    assert np.all(np.abs(experts.inputs_mm) <= 8.0 + 1e-12)


def test_diversity_term_spreads_a_pairs_trajectories_and_alpha_0_removes_it():
    model = linear_narx()

    def spread(alpha: float) -> float:
        config = ExpertConfig(horizon=20, per_pair=3, alpha=alpha, max_iterations=80, settle_s=2.0)
        experts = generate_experts(model, config, pairs=[(0, 8)])
        paths = experts.positions_mm
        return float(
            np.mean([np.linalg.norm(paths[i] - paths[j], axis=1).sum() for i in range(3) for j in range(i)])
        )

    assert spread(1.0) > 5 * spread(0.0) + 1.0


@pytest.fixture(scope="module")
def small_experts():
    return generate_experts(
        linear_narx(),
        ExpertConfig(grid=2, extent=0.5, horizon=20, per_pair=2, max_iterations=40, settle_s=2.0),
    )


def test_all_ordered_pairs_are_solved_in_one_batch(small_experts):
    assert len(small_experts) == 32  # 2 × 2 = 4 points → 16 ordered pairs × 2 trajectories
    pairs = set(zip(small_experts.start.tolist(), small_experts.goal.tolist(), strict=True))
    assert pairs == {(a, b) for a in range(4) for b in range(4)}


def test_expert_file_round_trips(tmp_path, small_experts):
    path = tmp_path / "experts.npz"
    small_experts.save(path)
    loaded = ExpertSet.load(path)
    np.testing.assert_array_equal(loaded.inputs_mm, small_experts.inputs_mm)
    assert loaded.config == small_experts.config


def test_demos_replayed_in_the_env_reproduce_the_optimisers_positions(small_experts, tmp_path):
    demos = replay_experts(linear_narx(), small_experts)
    horizon = small_experts.config.horizon
    assert len(demos.step) == len(small_experts) * horizon
    np.testing.assert_allclose(
        demos.positions_mm.reshape(-1, horizon, 3), small_experts.positions_mm, atol=1e-9
    )
    assert demos.truncated.sum() == len(small_experts)
    demos.to_parquet(tmp_path / "demos.parquet", {"env_id": "tdcr/Reach-v0"})
    loaded = Demonstrations.from_parquet(tmp_path / "demos.parquet")
    stored_as_float32 = {"observation", "action", "reward", "next_observation"}
    for field in dataclasses.fields(Demonstrations):  # every field comes back
        original, read = getattr(demos, field.name), getattr(loaded, field.name)
        assert read.shape == original.shape, field.name
        if field.name in stored_as_float32:
            np.testing.assert_array_equal(read, original.astype(np.float32), err_msg=field.name)
        else:
            np.testing.assert_array_equal(read, original, err_msg=field.name)
    np.testing.assert_allclose(
        loaded.positions_mm.reshape(-1, horizon, 3), small_experts.positions_mm, atol=1e-9
    )


def test_cloned_student_fits_held_out_demos_and_beats_a_random_policy():
    model = linear_narx()
    experts = generate_experts(
        model, ExpertConfig(grid=3, extent=0.5, horizon=40, per_pair=1, max_iterations=40, settle_s=2.0)
    )
    demos = replay_experts(model, experts)
    env = ReachEnv(NarxBackend(model), LocalTask(experts.points_mm[0]))
    result = clone(demos, env, SacConfig(seed=0), CloneConfig(max_epochs=150, patience=15))
    assert result.validation_mse[result.best_epoch] < 0.05
    assert result.validation_mse[result.best_epoch] < 0.3 * result.validation_mse[0]
    goal = experts.points_mm[7]
    evaluate = goal_evaluator(NarxBackend(model), goal)
    student = evaluate(lambda o: result.model.predict(o, deterministic=True)[0])["score_mm"]
    rng = np.random.default_rng(0)
    random_policy = evaluate(lambda o: rng.uniform(-1, 1, 2))["score_mm"]
    assert student < 0.5 * random_policy


@pytest.mark.parametrize(
    ("points_for_two", "n_commands", "expected"),
    [(3, 2, 3), (5, 2, 5), (9, 2, 9), (3, 4, 2), (5, 4, 3), (9, 4, 3), (1, 4, 1), (3, 1, 9)],
)
def test_a_grid_for_more_motors_keeps_about_as_many_points(points_for_two, n_commands, expected):
    """⌈k^(2/n)⌉ per motor: 5² = 25 points for two motors, 3⁴ = 81 for four; 3² = 9 → 2⁴ = 16."""
    assert points_per_motor(points_for_two, n_commands) == expected
    assert len(command_grid(points_for_two, 0.5, 8.0, n_commands)) == expected**n_commands
