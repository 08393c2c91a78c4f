"""The study's statistics: steps to the threshold, area under the curve, bootstrap
confidence intervals, and the verdict of each arm against random (the rules are in
:mod:`tdcr.experiments.study`'s docstring)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats
from scipy.stats import mannwhitneyu

from tdcr.envs.tasks import EPISODE_STEPS

BOOTSTRAP_SAMPLES = 4000


def bootstrap_ci(
    values: np.ndarray, statistic, rng: np.random.Generator, level: float = 0.95
) -> tuple[float, float]:
    """Bias-corrected and accelerated (BCa) bootstrap CI of ``statistic`` over the first axis
    (:func:`scipy.stats.bootstrap`; BCa suits the 5–10 seeds of a study). One value, or values
    that are all equal, give the point itself; where BCa is undefined (e.g. 2 values whose
    jackknife is degenerate) the percentile interval is used."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1 or np.all(values == values[0]):
        point = float(statistic(values, axis=0))
        return point, point
    for method in ("BCa", "percentile"):
        interval = stats.bootstrap(
            (values,),
            statistic,
            n_resamples=BOOTSTRAP_SAMPLES,
            confidence_level=level,
            method=method,
            rng=rng,
        ).confidence_interval
        if np.isfinite(interval.low) and np.isfinite(interval.high):
            break
    return float(interval.low), float(interval.high)


def steps_to_threshold(evaluations: list[dict], threshold_mm: float) -> float:
    """First evaluated step from which the score stays below the threshold (inf if never).

    "Stays": a warm start that begins below the threshold and is then washed out by the
    first updates has not reached it.
    """
    reached = float("inf")
    for evaluation in reversed(evaluations):
        if evaluation["score_mm"] >= threshold_mm:
            break
        reached = float(evaluation["step"])
    return reached


def area_under_curve(evaluations: list[dict]) -> float:
    """Mean score over the run (trapezoid over steps / span), mm."""
    steps = np.array([e["step"] for e in evaluations], dtype=float)
    scores = np.array([e["score_mm"] for e in evaluations])
    return (
        float(np.trapezoid(scores, steps) / (steps[-1] - steps[0]))
        if steps[-1] > steps[0]
        else float(scores[0])
    )


@dataclass
class ArmSummary:
    name: str
    steps: np.ndarray
    scores: np.ndarray
    """(seeds, evaluations) steady-state errors, mm."""
    to_threshold: np.ndarray
    auc: np.ndarray
    final: np.ndarray
    compute_seconds_per_step: float
    final_rollouts: list[dict]
    """Metrics of each seed's last rollout (RMS error, oscillation index, ...)."""
    best_rollouts: list[dict] = field(default_factory=list)
    """Metrics of each seed's best policy's rollout (the policy with the highest evaluation
    return, which the thesis deploys: figs. 4.11, 4.12, 4.16); empty for seeds without one."""

    def metrics(self, rng: np.random.Generator, budget: int) -> dict:
        finite = np.where(np.isfinite(self.to_threshold), self.to_threshold, 2 * budget)
        low, high = bootstrap_ci(finite, np.median, rng)
        return {
            "seeds": len(self.scores),
            "steps_to_threshold_median": censored(float(np.median(finite)), budget),
            "steps_to_threshold_ci95": [censored(low, budget), censored(high, budget)],
            "seeds_reaching_threshold": int(np.isfinite(self.to_threshold).sum()),
            "final_error_mm_mean": float(self.final.mean()),
            "final_error_mm_ci95": list(bootstrap_ci(self.final, np.mean, rng)),
            "auc_mm_mean": float(self.auc.mean()),
            "auc_mm_ci95": list(bootstrap_ci(self.auc, np.mean, rng)),
            "initial_error_mm_mean": float(self.scores[:, 0].mean()),
            "compute_ms_per_plant_step": 1000 * self.compute_seconds_per_step,
            **{
                f"last_rollout_{key}_mean": float(np.mean([r[key] for r in self.final_rollouts]))
                for key in ("rms_error_mm", "oscillation_index_mm_s")
                if self.final_rollouts and all(key in r for r in self.final_rollouts)
            },
            **self._best_rollout_metrics(rng),
        }

    def _best_rollout_metrics(self, rng: np.random.Generator) -> dict:
        """Median (and its CI) over seeds of the best policy's steady-state error."""
        if not self.best_rollouts or len(self.best_rollouts) < len(self.scores):
            return {}
        errors = np.array([r["steady_state_error_mm"] for r in self.best_rollouts])
        return {
            "best_policy_error_mm_median": float(np.median(errors)),
            "best_policy_error_mm_ci95": list(bootstrap_ci(errors, np.median, rng)),
        }


def censored(value: float, budget: int) -> float | str:
    return f"> {budget}" if value > budget else value


MIN_SEEDS_FOR_VERDICT = 3
"""Fewest seeds per arm for a verdict: with n seeds per arm the one-sided Mann–Whitney U
test's smallest possible p-value is 1/C(2n, n), 1/6 ≈ 0.17 for 2 seeds and 0.05 for 3."""
UNDECIDED = "budget too small to decide"


def undecided_reason(arm: dict, baseline: dict, baseline_name: str = "random") -> str | None:
    """Why a budget is too small to decide against the baseline, or None if it is not.

    Deciding needs at least :data:`MIN_SEEDS_FOR_VERDICT` seeds in both arms and the
    baseline's own steps to the threshold measured: both ends of its 95 % CI within the
    budget. A baseline that has not stayed below the threshold within the budget makes every
    arm that has look "reduced", however it does later (a warm start that begins below the
    threshold and is washed out after the budget).
    """
    seeds = min(arm["seeds"], baseline["seeds"])
    if seeds < MIN_SEEDS_FOR_VERDICT:
        return f"{seeds} seeds, a verdict needs at least {MIN_SEEDS_FOR_VERDICT}"
    if any(isinstance(v, str) for v in baseline["steps_to_threshold_ci95"]):
        low, high = baseline["steps_to_threshold_ci95"]
        return f"{baseline_name}'s steps to the threshold not measured within the budget (CI {low} to {high})"
    return None


def verdicts(
    arms: dict[str, ArmSummary], figures: dict[str, dict], baseline: str = "random"
) -> dict[str, dict]:
    """Does each warm start reduce sample complexity against ``baseline``? (Or is the budget
    too small to decide, :func:`undecided_reason`.)"""
    if baseline not in arms:
        return {}
    base_low, base_high = (_numeric(v) for v in figures[baseline]["steps_to_threshold_ci95"])
    out = {}
    for name, arm in arms.items():
        if name == baseline:
            continue
        low, high = (_numeric(v) for v in figures[name]["steps_to_threshold_ci95"])
        reason = undecided_reason(figures[name], figures[baseline], baseline)
        verdict = (
            UNDECIDED
            if reason
            else "reduced"
            if high < base_low
            else "increased"
            if low > base_high
            else "no evidence"
        )
        p_value = (
            float(mannwhitneyu(arm.auc, arms[baseline].auc, alternative="less").pvalue)
            if len(arm.auc) > 1
            else None
        )
        out[name] = {
            "sample_complexity": verdict,
            **({"undecided_because": reason} if reason else {}),
            "fewer_steps_factor": None
            if reason
            else fewer_steps_factor(
                figures[baseline]["steps_to_threshold_median"], figures[name]["steps_to_threshold_median"]
            ),
            "auc_lower_than_random_p": p_value,
            "steps_to_threshold_ci95": figures[name]["steps_to_threshold_ci95"],
            "random_steps_to_threshold_ci95": figures[baseline]["steps_to_threshold_ci95"],
        }
    return out


def fewer_steps_factor(baseline_median: float | str, arm_median: float | str) -> float | str | None:
    """How many times fewer plant steps the arm needed than the baseline (medians); the arm's
    count is taken as at least one episode (200 steps, the evaluation resolution). A censored
    baseline gives a lower bound ("> x"); a censored arm gives None (no factor)."""
    if isinstance(arm_median, str):
        return None
    arm_steps = max(float(arm_median), float(EPISODE_STEPS))
    if isinstance(baseline_median, str):
        return f"> {_numeric_bound(baseline_median) / arm_steps:.3g}"
    return float(baseline_median) / arm_steps


def _numeric_bound(censored: str) -> float:
    return float(censored.removeprefix("> "))


def _numeric(value: float | str) -> float:
    return float("inf") if isinstance(value, str) else float(value)
