"""The best evaluated policy of a run (``best_policy.pt``): kept beside the final one, chosen by
the highest validation return (thesis figs. 4.11, 4.12, 4.16), residual runs included."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.monitor import Monitor

from tdcr.envs import ENV_ID, LocalTask, NarxBackend
from tdcr.envs.evaluation import goal_evaluator
from tdcr.policies.policy_file import PolicyFile, save_actor_of
from tdcr.sac.callbacks import best_evaluation
from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
from tdcr.sac.learner import BEST_POLICY, TdcrSAC, train_sac
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -180.0])
SCHEDULE = [0, 200, 400]


def local_env():
    return Monitor(gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(GOAL)))


def scripted_returns(returns):
    """The real goal evaluator, with its return replaced by the next of ``returns`` (so that the
    best evaluation is known in advance) and the real one kept as ``true_return``."""
    evaluate = goal_evaluator(NarxBackend(linear_narx()), GOAL)
    queue = list(returns)

    def evaluator(policy):
        metrics = evaluate(policy)
        return {**metrics, "true_return": metrics["return"], "return": queue.pop(0)}

    return evaluator


def test_best_evaluation_is_the_highest_return_and_the_earliest_of_equals():
    runs = [{"step": 0, "return": -5.0}, {"step": 200, "return": -1.0}, {"step": 400, "return": -1.0}]
    assert best_evaluation(runs) == {"index": 1, "step": 200, "return": -1.0}
    assert best_evaluation([]) is None


def test_the_best_policy_is_the_one_evaluated_at_the_best_evaluation_not_the_last(tmp_path):
    folder = tmp_path / "run"
    run = SacRun(SacConfig(seed=0), 400, SCHEDULE)
    result = train_sac(local_env(), scripted_returns([-3.0, -1.0, -2.0]), run, folder, checkpoint_every=0)
    scores = [e["score_mm"] for e in result.state.evaluations]
    assert len(set(scores)) == 3  # three different policies were evaluated
    best = PolicyFile(folder / BEST_POLICY)
    assert best.metadata["best_evaluation"]["index"] == 1
    assert best.metadata["best_evaluation"]["step"] == 200
    assert best.metadata["trained_steps"] == 200
    evaluate = goal_evaluator(NarxBackend(linear_narx()), GOAL)
    # the file replays evaluation 1 (float32 policy file vs SB3's predict: same net)
    assert evaluate(best)["score_mm"] == pytest.approx(scores[1], abs=1e-4)
    # the final file is another policy (evaluation 2, then the gradient step of step 400)
    assert abs(evaluate(PolicyFile(folder / "policy.pt"))["score_mm"] - scores[1]) > 1e-2
    recorded = json.loads((folder / "result.json").read_text())["best_evaluation"]
    assert recorded["index"] == 1 and recorded["score_mm"] == scores[1]


def test_a_resumed_run_keeps_the_best_of_its_earlier_evaluations(tmp_path):
    folder = tmp_path / "run"
    run = SacRun(SacConfig(seed=1), 400, SCHEDULE)
    train_sac(local_env(), scripted_returns([-1.0, -2.0, -3.0]), run, folder, checkpoint_every=200)
    assert PolicyFile(folder / BEST_POLICY).metadata["best_evaluation"]["step"] == 0
    stamp = (folder / BEST_POLICY).stat().st_mtime_ns
    # continue from the checkpoint at step 200 (evaluations 0 and 200 done): step 400 is redone
    resumed = train_sac(local_env(), scripted_returns([-1.5]), run, folder, checkpoint_every=200, resume=True)
    assert [e["step"] for e in resumed.state.evaluations] == SCHEDULE
    assert (folder / BEST_POLICY).stat().st_mtime_ns == stamp  # −1.5 does not beat −1 from before
    assert PolicyFile(folder / BEST_POLICY).metadata["best_evaluation"]["step"] == 0


def test_a_residual_runs_best_policy_deploys_guide_plus_correction(tmp_path):
    guide = save_actor_of(
        TdcrSAC("MlpPolicy", local_env(), **SacConfig(seed=3).sb3_kwargs()), tmp_path / "g.pt"
    )
    warm = WarmStartConfig(guide="residual", residual_scale=0.1)
    run = SacRun(SacConfig(seed=2), 200, [0, 200], warm, guide=guide)
    # the last evaluation is the best: same weights as policy.pt
    result = train_sac(local_env(), scripted_returns([-2.0, -1.0]), run, tmp_path / "run", checkpoint_every=0)
    best = PolicyFile(tmp_path / "run" / BEST_POLICY)
    assert best.metadata["residual_of"] == {"guide": str(guide), "scale": 0.1}
    observations = np.random.default_rng(0).uniform(-1, 1, (5, 90)).astype(np.float32)
    corrections = best.mean_actions(torch.as_tensor(observations)).numpy()
    for observation, correction in zip(observations, corrections, strict=True):
        expected = np.clip(PolicyFile(guide)(observation) + 0.1 * correction, -1, 1)
        np.testing.assert_allclose(best(observation), expected, atol=1e-6)
        np.testing.assert_allclose(best(observation), result.policy(observation), atol=1e-3)  # + 1 step
    assert np.abs(np.array([best(o) for o in observations]) - corrections).max() > 1e-2  # not alone
