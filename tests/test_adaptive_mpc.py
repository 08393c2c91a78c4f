"""Refitting a model on new data (:mod:`tdcr.sysid.refine`) and adaptive MPC on it
(:mod:`tdcr.control.adaptive`), against exactly linear NARX models whose answer is known: the
model before a change (pole 0.7) and after it (pole 0.85, a slower plant; same structure and
normalisation, so the second is reachable from the first)."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.control import MpcConfig
from tdcr.control.adaptive import AdaptationConfig, AdaptiveMpc, refit
from tdcr.envs import NarxBackend
from tdcr.envs.evaluation import rollout
from tdcr.policies.mpc import controller_for
from tdcr.sysid.refine import held_out_rmse, refine_arrays
from tdcr.sysid.synthetic import linear_narx

BEFORE, AFTER = linear_narx(0.7), linear_narx(0.85)


def staircase_run(model, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``model``'s free run under random commands held 20 samples each, from rest."""
    commands = np.repeat(np.random.default_rng(seed).uniform(-8, 8, (samples // 20, 2)), 20, axis=0)
    rest = np.tile([0.0, 0.0, -180.0], (model.structure.max_delay, 1))
    return commands, model.free_run_mm(commands, rest)


def test_a_refit_without_a_prior_finds_the_changed_system_and_an_infinite_prior_keeps_the_model():
    """The changed system is in the model's family and its one-step errors are zero at its
    own weights: LM without a prior (λ = 0) finds it to rounding on an unseen run; with λ → ∞
    the MAP step stays at the prior's mean, the old weights."""
    fit, unseen = staircase_run(AFTER, 600, 1), staircase_run(AFTER, 400, 2)
    before = held_out_rmse(BEFORE, *unseen)
    assert before > 0.01  # the change is visible: 5 % of the output range
    found = refine_arrays(BEFORE, *fit, epochs=10, prior_weight=0.0)
    assert held_out_rmse(found, *unseen) < 1e-9
    kept = refine_arrays(BEFORE, *fit, epochs=10, prior_weight=1e12)
    np.testing.assert_allclose(kept.weights.flat, BEFORE.weights.flat, atol=1e-8)
    # in between, the prior trades the new data against the old weights: part of the way
    between = held_out_rmse(refine_arrays(BEFORE, *fit, epochs=10, prior_weight=1.0), *unseen)
    assert 1e-9 < between < before


def test_the_guard_keeps_the_old_model_when_the_recent_samples_say_it_is_better():
    """A window whose fit part is the changed plant's and whose held-out end is the old
    plant's again: the refit learns the change, predicts the recent samples worse, and the
    guard keeps the old model; with the whole window the changed plant's, it takes the refit."""
    config = AdaptationConfig(window=400, epochs=10, prior_weight=0.0, background=False)
    changed_u, changed_y = staircase_run(AFTER, 300, 3)
    back_u, back_y = staircase_run(BEFORE, 100, 4)
    model, guard = refit((BEFORE, np.vstack([changed_u, back_u]), np.vstack([changed_y, back_y]), config))
    assert model is BEFORE and not guard["accepted"] and guard["new_rmse"] > guard["old_rmse"]
    model, guard = refit((BEFORE, *staircase_run(AFTER, 400, 5), config))
    assert model is not BEFORE and guard["accepted"] and guard["new_rmse"] < 0.1 * guard["old_rmse"]


def test_adaptive_mpc_refits_on_its_own_closed_loop_and_switches_on_schedule():
    """MPC on the old model driving the changed one (a model backend): once the window is full
    it refits every ``refit_every`` steps and uses a refit ``apply_after`` steps after
    submitting it; the model it ends with predicts the changed plant (on an unseen staircase)
    better than the old one."""
    plant = NarxBackend(AFTER)
    config = AdaptationConfig(
        window=300, refit_every=150, apply_after=25, epochs=10, prior_weight=1.0, background=False
    )
    adaptive = AdaptiveMpc(controller_for(BEFORE, plant, MpcConfig(horizon=8, iterations=2)), config)
    goals = np.array([[30.0, -20.0, -180.0], [-25.0, 30.0, -180.0], [10.0, 10.0, -180.0]])
    reference = np.repeat(np.tile(goals, (4, 1)), 60, axis=0)  # 720 steps, a goal every 1.5 s
    rollout(adaptive, plant, reference, steps_per_goal=60)
    refits = adaptive.stats.refits
    assert len(refits) >= 2 and all(r["applied"] == r["submitted"] + 25 for r in refits)
    assert refits[0]["submitted"] == 300  # steps count from 0: the 301st observation completes sample 300
    assert any(r["accepted"] for r in refits) and adaptive.stats.late == 0
    unseen = staircase_run(AFTER, 400, 6)
    # closed-loop data excite less than a staircase, and λ = 1 keeps part of the old weights:
    # better by a quarter at least (0.47 of the old model's error here)
    assert held_out_rmse(adaptive.model, *unseen) < 0.75 * held_out_rmse(BEFORE, *unseen)


def test_adaptive_mpc_refits_in_a_worker_process_and_matches_the_inline_refit():
    """In the background the same refit is made by a worker process: the model it switches
    to is bit for bit the inline one's (the machine keeps up with one 300-sample refit in 25
    steps of a model backend, or it is counted late and applied when it is done)."""
    models = []
    for background in (False, True):
        plant = NarxBackend(AFTER)
        config = AdaptationConfig(
            window=300, refit_every=1_000, apply_after=25, epochs=5, background=background
        )
        adaptive = AdaptiveMpc(controller_for(BEFORE, plant, MpcConfig(horizon=8, iterations=2)), config)
        reference = np.repeat(np.array([[30.0, -20.0, -180.0], [-25.0, 30.0, -180.0]] * 3), 80, axis=0)
        rollout(adaptive, plant, reference, steps_per_goal=80)
        adaptive.close()
        assert len(adaptive.stats.refits) == 1
        models.append(adaptive.model)
    np.testing.assert_array_equal(models[0].weights.flat, models[1].weights.flat)


@pytest.mark.parametrize(
    "change", [{"window": 50}, {"held_out": 0.6}, {"prior_weight": -1.0}, {"epochs": 0}, {"apply_after": -1}]
)
def test_an_adaptation_that_cannot_work_is_refused(change):
    with pytest.raises(ValueError):
        AdaptationConfig(**change)
