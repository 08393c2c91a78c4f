"""Analytic policy gradients through the NARX model: the same MDP as the env,
correct gradients, learning on a known linear system, reproducibility, policy-file use."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from tdcr.apg.config import ApgConfig, make_actor
from tdcr.apg.learner import horizon_weights, train_apg
from tdcr.apg.rollout import (
    Bank,
    ModelRollout,
    episode_goals,
    goal_profile,
    start_commands,
    torch_frames,
    torch_rewards,
)
from tdcr.apg.sim_expert import lag_bound, train_apg_sim_expert
from tdcr.envs import LocalTask, NarxBackend, ReachEnv, TrackTask
from tdcr.envs.evaluation import goal_evaluator
from tdcr.envs.reach import observation_frames, rewards
from tdcr.plant import TwinConfig
from tdcr.policies.policy_file import PolicyFile, PolicyFileError, mean_action, warm_start
from tdcr.policies.setup import RunSpec
from tdcr.sysid.narx import model_workspace
from tdcr.sysid.synthetic import linear_narx

GOAL_MM = np.array([35.0, -17.5, -180.0])
"""Where the linear model settles at command (4, -2) mm: x = 70·A/8, y = 70·B/8."""


def test_torch_frames_and_rewards_equal_the_env_definitions():
    workspace = model_workspace(linear_narx())
    rng = np.random.default_rng(0)
    positions = rng.uniform([-150, -150, -260], [150, 150, -100], (64, 3))  # beyond the bounds too
    positions[0] = GOAL_MM  # distance 0
    goals = np.tile(GOAL_MM, (64, 1))
    actions = rng.uniform(-1, 1, (64, 2))
    weights = np.array([1.0, 0.0, 1.0])
    low, span = torch.as_tensor(workspace.low_mm), torch.as_tensor(workspace.span_mm)
    goal_n = torch.as_tensor(workspace.normalise(goals))
    ours = torch_frames(low, span, torch.as_tensor(positions), torch.as_tensor(actions), goal_n)
    np.testing.assert_allclose(
        ours.numpy(), observation_frames(workspace, positions, actions, goals), atol=1e-6
    )
    reward = torch_rewards(low, span, torch.as_tensor(positions), goal_n, torch.as_tensor(weights))
    np.testing.assert_allclose(reward.numpy(), rewards(workspace, positions, goals, weights), atol=1e-6)


@pytest.mark.parametrize(("delay", "motion", "actuation"), [(0, 0.0, 0.0), (2, 0.0, 0.0), (1, 0.5, 0.2)])
def test_model_rollout_equals_the_env_step_by_step(delay, motion, actuation):
    """The differentiable episodes are ReachEnv's episodes: same rewards for the same policy
    (the training loss's smoothing δ set to 1e-9: within δ of the reward)."""
    model = linear_narx()
    config = ApgConfig(
        batch=3,
        horizon=30,
        action_delay_steps=delay,
        goal_bank=0,
        smoothing=1e-9,
        motion_penalty=motion,
        action_penalty=actuation,
    )
    commands = np.array([[0.0, 0.0], [4.0, -2.0], [-6.0, 5.0]])
    bank = Bank(commands, np.column_stack([commands * 70 / 8, np.full(3, -180.0)]))
    rollout = ModelRollout([model], model_workspace(model), np.ones(3), config)
    episodes = {
        "start": np.array([0, 1, 2]),
        "goal": np.array([1, 2, 0]),
        "member": np.zeros(3, dtype=int),
        "delay": np.full(3, delay),
        "gain": np.ones(3),
    }
    actor = make_actor(config, rollout.layout)
    with torch.no_grad():
        ours = rollout.run(actor, bank, episodes).numpy()
    for i in range(3):
        task = LocalTask(bank.positions_mm[episodes["goal"][i]], start_command=commands[episodes["start"][i]])
        env = ReachEnv(
            NarxBackend(model, action_delay_steps=delay),
            task,
            motion_penalty=motion,
            action_penalty=actuation,
        )
        observation, _ = env.reset(seed=0)
        for t in range(30):
            with torch.no_grad():
                action = mean_action(actor, torch.as_tensor(observation)[None])[0].numpy()
            observation, reward, *_ = env.step(action)
            assert ours[i, t] == pytest.approx(reward, abs=1e-5)


def test_horizon_weights_weigh_the_settled_part_and_keep_mean_one():
    """4 steps, settled from step 2 with weight 3: (1, 1, 3, 3) / 2."""
    np.testing.assert_allclose(horizon_weights(4, 2, 3.0), [0.5, 0.5, 1.5, 1.5])
    np.testing.assert_allclose(horizon_weights(5, 0, 7.0), np.ones(5))


def test_goal_profile_is_the_skew_sine_then_held():
    """Over 4 steps: τ − sin(2πτ)/2π at τ = k/4: 0, 1/4 − 1/2π, 1/2, 3/4 + 1/2π, 1, then 1."""
    profile = goal_profile(np.array([4, 0]), 6)
    third = 1 / (2 * np.pi)
    np.testing.assert_allclose(profile[0], [0, 0.25 - third, 0.5, 0.75 + third, 1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(profile[1], np.ones(7))


def test_blended_goals_and_near_starts_come_from_the_bank():
    bank = Bank(np.array([[0.0, 0.0], [4.0, -2.0]]), np.array([[0.0, 0.0, -180.0], GOAL_MM]))
    episodes = {
        "start": np.array([0, 0]),
        "goal": np.array([1, 1]),
        "other_goal": np.array([0, 0]),
        "blend": np.array([0.0, 0.25]),
        "near": np.array([False, True]),
        "start_offset_mm": np.array([[0.3, 0.3], [0.5, -0.25]]),
    }
    np.testing.assert_allclose(episode_goals(bank, episodes), [GOAL_MM, [26.25, -13.125, -180.0]])
    np.testing.assert_allclose(start_commands(bank, episodes), [[0.0, 0.0], [4.5, -2.25]])
    config = ApgConfig(batch=2000, horizon=80, blend_goals=0.5, near_starts=0.25, moving_goals=0.1)
    rollout = ModelRollout([linear_narx()], model_workspace(linear_narx()), np.ones(3), config)
    drawn = rollout.draw(bank, np.random.default_rng(0))
    assert np.mean(drawn["blend"] > 0) == pytest.approx(0.5, abs=0.05)
    assert drawn["blend"].max() <= 0.5 and np.abs(drawn["start_offset_mm"]).max() <= 0.5
    assert np.mean(drawn["near"]) == pytest.approx(0.25, abs=0.04)
    moving = drawn["move"][drawn["move"] > 0]
    assert len(moving) / 2000 == pytest.approx(0.1, abs=0.03) and moving.min() >= 20 and moving.max() <= 60


def test_a_moving_goal_episode_equals_the_env_on_its_reference():
    """An episode whose goal moves along the skew sine from neutral is ReachEnv on the
    TrackTask of that reference, reward for reward (shaping included)."""
    model = linear_narx()
    shaping = {"motion_penalty": 0.5, "action_penalty": 0.2}
    config = ApgConfig(batch=1, horizon=30, goal_bank=0, smoothing=1e-9, **shaping)
    bank = Bank(np.array([[0.0, 0.0], [4.0, -2.0]]), np.array([[0.0, 0.0, -180.0], GOAL_MM]))
    rollout = ModelRollout([model], model_workspace(model), np.ones(3), config)
    episodes = {
        "start": np.array([0]),
        "goal": np.array([1]),
        "member": np.zeros(1, dtype=int),
        "delay": np.zeros(1, dtype=int),
        "gain": np.ones(1),
        "move": np.array([12]),
    }
    actor = make_actor(config, rollout.layout)
    with torch.no_grad():
        ours = rollout.run(actor, bank, episodes).numpy()[0]
    start = NarxBackend(model).reset(None).position_mm
    reference = start + goal_profile(np.array([12]), 30)[0][:, None] * (GOAL_MM - start)
    env = ReachEnv(NarxBackend(model), TrackTask(reference), **shaping)
    observation, _ = env.reset(seed=0)
    for t in range(30):
        with torch.no_grad():
            action = mean_action(actor, torch.as_tensor(observation)[None])[0].numpy()
        observation, reward, *_ = env.step(action)
        assert ours[t] == pytest.approx(reward, abs=1e-5)


def test_policy_gradient_matches_finite_differences():
    """The gradient through the closed loop (policy → NARX → frames → policy ...) is right."""
    model = linear_narx()
    config = ApgConfig(batch=4, horizon=15, goal_bank=0, max_delay_steps=1, gain_spread=0.1)
    bank = Bank(np.array([[0.0, 0.0], [4.0, -2.0]]), np.array([[0.0, 0.0, -180.0], GOAL_MM]))
    rollout = ModelRollout([model, linear_narx(0.5)], model_workspace(model), np.ones(3), config)
    episodes = rollout.draw(bank, np.random.default_rng(1))
    torch.manual_seed(0)  # the actor's initial weights, whatever tests ran before in this process
    actor = make_actor(config, rollout.layout).double()

    def loss() -> torch.Tensor:
        return -rollout.run(actor, bank, episodes).mean()

    actor.zero_grad()
    loss().backward()
    parameter = actor.mu.bias
    analytic = parameter.grad.clone()
    assert torch.all(torch.isfinite(analytic)) and analytic.abs().max() > 1e-6
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.latent_pi.parameters())
    for k in range(2):
        with torch.no_grad():
            parameter[k] += 1e-6
            up = float(loss())
            parameter[k] -= 2e-6
            down = float(loss())
            parameter[k] += 1e-6
        assert analytic[k].item() == pytest.approx((up - down) / 2e-6, rel=1e-4, abs=1e-9)


def small_config(seed: int, iterations: int) -> ApgConfig:
    """Batch 16 (the default's 256 / 16) at a third of the default's learning rate: 3e-3 with
    so small a batch is at the edge (measured: 17 % of the validations after iteration 30
    were above 5 mm, spikes to 23 mm, against 5 % at 1e-3); validated every 10 iterations."""
    return ApgConfig(
        iterations=iterations,
        batch=16,
        horizon=80,
        goal_bank=0,
        evaluations=11,
        learning_rate=1e-3,
        seed=seed,
    )


def train_small(tmp_path, seed: int = 0, iterations: int = 100):
    model = linear_narx()
    evaluator = goal_evaluator(NarxBackend(model), GOAL_MM, steps=80)
    commands = np.array([[0.0, 0.0], [4.0, -2.0]])
    positions = np.column_stack([commands * 70 / 8, np.full(2, -180.0)])
    return train_apg(
        [model],
        commands,
        positions,
        np.ones(3),
        small_config(seed, iterations),
        tmp_path,
        evaluator,
        progress=False,
    )


def test_learner_reaches_a_reachable_goal_on_the_linear_system(tmp_path):
    """From neutral to (35, −17.5, −180) mm, reachable with the constant command (4, −2) mm.

    The linear model's pole is 0.7: the constant command leaves 0.7^t of the distance (39 mm)
    after t steps, 0.7^40 · 39 mm < 1e-4 mm over the last 1 s of the 2 s episode, so a policy
    can settle there exactly. A learned one settles near it, off by where the last Adam steps
    left its output at this one goal of the batch's many: that offset wanders by millimetres
    from one validation to the next (10 iterations apart), and the float path (CPU kernels,
    MKL's code path) decides where it wanders, so no single validation is asserted. The best
    of the 11 (the policy the learner keeps) is: below 5 mm, an eighth of the distance.
    Measured over 8 seeds × {ATen default, AVX-512, MKL_CBWR=COMPATIBLE, MKL_CBWR=AVX2} and
    8 more seeds × {default, AVX-512} (torch threads 1 and 2 give the same bits): best
    0.38–2.23 mm in all 48 runs, so the bound is 2.2× the worst. Of their validations after
    iteration 30, 5 % were above 5 mm (two runs drifted off to 14 mm from iteration 40 on;
    their best, 1.3 and 2.2 mm, came before). The untrained policy is far off (> 10 mm;
    28–50 mm measured)."""
    result = train_small(tmp_path)
    first, best = result.evaluations[0], result.best
    assert first["score_mm"] > 10.0
    assert best["score_mm"] < 5.0
    policy = PolicyFile(result.policy_path)
    final = goal_evaluator(NarxBackend(linear_narx()), GOAL_MM, steps=80)(policy)
    assert final["score_mm"] == pytest.approx(best["score_mm"], abs=1e-4)  # the best was kept


def test_learner_is_reproducible_from_its_seed(tmp_path):
    same = [train_small(tmp_path / f"run{k}", seed=3, iterations=4) for k in range(2)]
    other = train_small(tmp_path / "other", seed=4, iterations=4)
    load = lambda r: torch.load(r.policy_path, weights_only=True)["state_dict"]  # noqa: E731
    a, b, c = load(same[0]), load(same[1]), load(other)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_policy_file_warm_starts_sac_and_runs_as_a_policy(tmp_path):
    result = train_small(tmp_path, iterations=2)
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL_MM))
    sac = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [64, 64]}, seed=0)
    metadata = warm_start(sac, result.policy_path)
    assert metadata["learner"] == "apg"
    observation, _ = env.reset(seed=0)
    policy = PolicyFile(result.policy_path)
    sac_action = sac.predict(observation, deterministic=True)[0]
    np.testing.assert_allclose(sac_action, policy(observation), atol=1e-6)


def test_a_larger_network_warm_starts_sac_of_that_network_only(tmp_path):
    """``net_arch`` (128, 128): the file warm-starts SAC with net_arch [128, 128] (same
    actions) and is refused, with the sizes named, by SAC's default [64, 64]."""
    model = linear_narx()
    config = ApgConfig(iterations=1, batch=4, horizon=10, goal_bank=0, evaluations=2, net_arch=(128, 128))
    commands = np.array([[0.0, 0.0], [4.0, -2.0]])
    positions = np.column_stack([commands * 70 / 8, np.full(2, -180.0)])
    evaluator = goal_evaluator(NarxBackend(model), GOAL_MM, steps=10)
    result = train_apg([model], commands, positions, np.ones(3), config, tmp_path, evaluator, progress=False)
    env = ReachEnv(NarxBackend(model), LocalTask(GOAL_MM))
    sac = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [128, 128]}, seed=0)
    warm_start(sac, result.policy_path)
    observation, _ = env.reset(seed=0)
    ours = PolicyFile(result.policy_path)(observation)
    np.testing.assert_allclose(sac.predict(observation, deterministic=True)[0], ours, atol=1e-6)
    small = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [64, 64]}, seed=0)
    with pytest.raises(PolicyFileError, match="128"):
        warm_start(small, result.policy_path)


def test_lag_bound_is_the_distance_a_lagging_tip_trails_by():
    """A reference moving 0.5 mm per step, followed 11 steps late: 5.5 mm behind once moving;
    the same for another path the tip follows, measured against the reference."""
    reference = np.column_stack([0.5 * np.arange(400), np.zeros(400), np.full(400, -180.0)])
    bound = lag_bound(reference, 11)
    assert bound["steady_state_error_mm"] == pytest.approx(5.5)
    assert lag_bound(reference, 0)["rms_error_mm"] == 0.0
    # following a path 3 mm off the reference in y: 3 mm on time, √(5.5² + 3²) 11 steps late
    off = reference + np.array([0.0, 3.0, 0.0])
    assert lag_bound(reference, 0, followed_mm=off)["rms_error_mm"] == pytest.approx(3.0)
    assert lag_bound(reference, 11, followed_mm=off)["steady_state_error_mm"] == pytest.approx(
        np.hypot(5.5, 3.0)
    )


def test_apg_sim_expert_writes_a_policy_that_loads_and_its_rollouts(tmp_path):
    """The pipeline's sim expert stage on the linear model: a policy file for SAC warm starts,
    rollouts on the model and zero-shot on the twin (both references), the lag bound."""
    model_path = tmp_path / "model.npz"
    linear_narx().save(model_path)
    spec = RunSpec(backend="model", model_path=str(model_path), task="global")
    config = ApgConfig(iterations=2, batch=4, horizon=20, goal_bank=4, evaluations=2)
    result = train_apg_sim_expert(spec, config, tmp_path / "expert", 0, TwinConfig(), "test")
    assert set(result["rollouts"]) == {"step", "skew", "plant", "plant_skew"}
    assert result["lag_bound"]["lag_steps"] == 11 and result["lag_bound"]["rms_error_mm"] > 0
    assert result["learner"]["learner"] == "apg"
    assert PolicyFile(tmp_path / "expert" / "policy.pt").observation_size == 90
    assert (tmp_path / "expert" / "rollouts.parquet").exists()
