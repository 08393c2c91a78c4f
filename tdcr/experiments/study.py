"""The sample-complexity study (thesis §3.5.3, fig. 4.13), repeated over seeds, with statistics.

An arm is a way of starting SAC on the plant (:class:`Arm`): the thesis's arms differ only
in the actor's initialisation (``random``: none; a policy file per seed for warm starts);
the warm starts beyond the thesis add prior data, critic pretraining, a guide policy, another
algorithm or reward shaping. Every (arm, seed) is one trial on the plant; all arms of a seed
share the SAC seed, so the random arm's initial network is the student's basis. As in the
thesis, arms from scratch get only valid readings, arms with a prior policy extrapolated
ones (:meth:`Arm.run_spec`). Per arm:

* learning curve: the deterministic evaluation's steady-state error (mm) against plant
  steps, mean over seeds with a 95 % bootstrap confidence interval;
* plant steps from which the error stays below ``threshold_mm`` (median over seeds, 95 %
  bootstrap CI; a seed that never gets there counts as "more than the budget");
* final error (last evaluation), area under the curve (mean error over the run, mm), the
  last rollout's RMS error and oscillation index, compute per plant step.

The verdict compares each arm with ``random``: *reduced* when its CI of steps to the
threshold lies entirely below random's, *increased* when entirely above, otherwise *no
evidence*; *budget too small to decide* with fewer than 3 seeds or while random's own steps
to the threshold are not measured within the budget (:func:`undecided_reason`); a one-sided
Mann–Whitney U test on the per-seed AUC backs it with a p-value, and
``fewer_steps_factor`` is random's median over the arm's (at least one episode, the
evaluation resolution).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from scipy import stats
from scipy.stats import mannwhitneyu

from tdcr.agents.config import SacConfig, WarmStartConfig, as_tuple
from tdcr.agents.setup import RunSpec
from tdcr.envs.tasks import EPISODE_STEPS
from tdcr.errors import TdcrError, refuse_unknown_keys
from tdcr.experiments.trials import run_trials
from tdcr.io import write_json_atomic
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plotting import new_figure, save_figure

BOOTSTRAP_SAMPLES = 4000


@dataclass(frozen=True)
class Arm:
    """One way of starting SAC on the plant. The default is SAC from scratch."""

    init: tuple[str, ...] | None = None
    """Policy file per seed copied into the actor (the thesis's warm start); None: random."""
    guide: tuple[str, ...] | None = None
    """Policy file per seed for ``warm.guide`` (residual base or jump-start guide)."""
    warm: WarmStartConfig = field(default_factory=WarmStartConfig)
    sac: dict = field(default_factory=dict)
    """SacConfig fields that differ from the study's (e.g. ``gradient_steps``, ``ent_coef``)."""
    spec: dict = field(default_factory=dict)
    """RunSpec fields that differ from the study's (e.g. reward shaping penalties). An arm
    from scratch (:attr:`from_scratch`) defaults to ``invalid_mode="valid_only"``; set
    ``{"invalid_mode": "extrapolate"}`` here to override."""

    @property
    def from_scratch(self) -> bool:
        """No prior policy: neither an initial actor nor a guide."""
        return self.init is None and self.guide is None

    def run_spec(self, study: RunSpec) -> RunSpec:
        """The study's RunSpec with this arm's overrides. An arm from scratch sees only valid
        readings unless its ``spec`` says otherwise: the thesis's from-scratch agent got only
        valid readings, the sim-trained policies invalid ones extrapolated online (eq. 3.7,
        SPEC §4), so the arms with a prior policy keep the study's ``invalid_mode``."""
        defaults = {"invalid_mode": "valid_only"} if self.from_scratch else {}
        return replace(study, **{**defaults, **self.spec})

    def to_dict(self) -> dict:
        return {
            "init": None if self.init is None else list(self.init),
            "guide": None if self.guide is None else list(self.guide),
            "warm": self.warm.to_dict(),
            "sac": self.sac,
            "spec": self.spec,
        }

    def __post_init__(self) -> None:
        for overrides, allowed, what in (
            (self.sac, {f.name for f in fields(SacConfig)}, "SacConfig"),
            (self.spec, {f.name for f in fields(RunSpec)}, "RunSpec"),
        ):
            refuse_unknown_keys(overrides, allowed, f"unknown {what} field(s) in an arm:")

    @classmethod
    def from_value(cls, value: Arm | dict | list | tuple | None) -> Arm:
        """An Arm from itself, None (random), a list of policy files, or :meth:`to_dict`'s dict."""
        if value is None or isinstance(value, Arm):
            return value or cls()
        if isinstance(value, list | tuple):
            return cls(init=tuple(str(v) for v in value))
        if not isinstance(value, dict):
            raise TdcrError(f"an arm is an object of arm fields or a list of policy files. Got {value!r}")
        refuse_unknown_keys(value, (f.name for f in fields(cls)), "unknown arm key(s)")
        files = {
            name: None if value.get(name) is None else as_tuple(value[name], f"arm {name}")
            for name in ("init", "guide")
        }
        return cls(
            **files,
            warm=WarmStartConfig.from_dict(value.get("warm", {})),
            sac=dict(value.get("sac", {})),
            spec=dict(value.get("spec", {})),
        )


@dataclass(frozen=True)
class StudyConfig:
    """What to compare and with how much."""

    arms: dict[str, Any] = field(default_factory=lambda: {"random": Arm()})
    """Arm name → :class:`Arm` (also accepted: None for random, a list of policy files per
    seed for an actor warm start, or an Arm's dict)."""
    seeds: int = 5
    episodes: int = 300
    """Training episodes per trial (× 200 plant steps)."""
    evaluations: int = 13
    eval_early: float = 2.0
    threshold_mm: float = 5.0
    spec: RunSpec = field(default_factory=lambda: RunSpec(backend="plant", task="local"))
    sac: SacConfig = field(default_factory=SacConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arms", {name: Arm.from_value(arm) for name, arm in self.arms.items()})

    @property
    def steps(self) -> int:
        return EPISODE_STEPS * self.episodes

    def to_dict(self) -> dict:
        return {
            "arms": {name: arm.to_dict() for name, arm in self.arms.items()},
            "seeds": self.seeds,
            "episodes": self.episodes,
            "evaluations": self.evaluations,
            "eval_early": self.eval_early,
            "threshold_mm": self.threshold_mm,
            "spec": self.spec.to_dict(),
            "sac": self.sac.to_dict(),
        }


def _per_seed(files: tuple[str, ...] | None, arm: str, what: str, seeds: int) -> tuple[str, ...] | None:
    """One file per seed; a single file serves every seed."""
    if files is not None and len(files) == 1:
        return files * seeds
    if files is not None and len(files) < seeds:
        raise TdcrError(f"arm {arm!r} has {len(files)} {what} files for {seeds} seeds")
    return files


def trial_specs(config: StudyConfig, folder: Path) -> list[dict[str, Any]]:
    """One picklable trial description per (arm, seed)."""
    trials = []
    for name, arm in config.arms.items():
        init = _per_seed(arm.init, name, "policy", config.seeds)
        guide = _per_seed(arm.guide, name, "guide", config.seeds)
        spec = arm.run_spec(config.spec)
        sac = SacConfig.from_dict({**config.sac.to_dict(), **arm.sac})
        for seed in range(config.seeds):
            trials.append(
                {
                    "arm": name,
                    "seed": seed,
                    "init": None if init is None else str(init[seed]),
                    "guide": None if guide is None else str(guide[seed]),
                    "warm": arm.warm.to_dict(),
                    "folder": str(folder / "trials" / f"{name}-seed{seed}"),
                    "steps": config.steps,
                    "evaluations": config.evaluations,
                    "eval_early": config.eval_early,
                    "spec": asdict(spec),
                    "sac": sac.to_dict(),
                    "checkpoint_every": 0,
                }
            )
    return trials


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

    def metrics(self, rng: np.random.Generator, budget: int) -> dict:
        finite = np.where(np.isfinite(self.to_threshold), self.to_threshold, 2 * budget)
        low, high = bootstrap_ci(finite, np.median, rng)
        return {
            "seeds": len(self.scores),
            "steps_to_threshold_median": _censored(float(np.median(finite)), budget),
            "steps_to_threshold_ci95": [_censored(low, budget), _censored(high, budget)],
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
        }


def _censored(value: float, budget: int) -> float | str:
    return f"> {budget}" if value > budget else value


def summarise(results: list[dict], config: StudyConfig) -> dict[str, ArmSummary]:
    """Group trial results by arm."""
    arms: dict[str, ArmSummary] = {}
    for name in config.arms:
        trials = sorted((r for r in results if r["arm"] == name), key=lambda r: r["seed"])
        steps = np.array([e["step"] for e in trials[0]["evaluations"]])
        scores = np.array([[e["score_mm"] for e in r["evaluations"]] for r in trials])
        seconds = np.mean([r["wall_seconds"] / max(r["steps"], 1) for r in trials])
        arms[name] = ArmSummary(
            name,
            steps,
            scores,
            np.array([steps_to_threshold(r["evaluations"], config.threshold_mm) for r in trials]),
            np.array([area_under_curve(r["evaluations"]) for r in trials]),
            scores[:, -1],
            seconds,
            [r.get("final_rollout", {}) for r in trials],
        )
    return arms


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


def _figure_for(arms: dict) -> tuple:
    """A wider figure when the legend must sit beside many arms."""
    many = len(arms) > 6
    return (*new_figure(width_in=9.5 if many else 6.4, height_in=5.0 if many else 4.0), many)


def arm_styles(names: list[str]) -> dict[str, dict]:
    """A distinct colour (and, past ten arms, a dashed line) per arm, the same in every plot."""
    colours = matplotlib.colormaps["tab10" if len(names) <= 10 else "tab20"]
    return {
        name: {"color": colours(k % colours.N), "ls": "-" if k < 10 else "--"} for k, name in enumerate(names)
    }


def plot_learning_curves(arms: dict[str, ArmSummary], path: Path, threshold_mm: float, rng) -> Path:
    """Mean ± 95 % bootstrap CI of the evaluation error per arm (fig. 4.13)."""
    figure, ax, many = _figure_for(arms)
    styles = arm_styles(list(arms))
    for arm in arms.values():
        mean = arm.scores.mean(axis=0)
        bands = np.array([bootstrap_ci(arm.scores[:, j], np.mean, rng) for j in range(arm.scores.shape[1])])
        style = styles[arm.name]
        ax.plot(arm.steps, mean, marker="o", ms=3, **style, label=f"{arm.name} ({len(arm.scores)} seeds)")
        ax.fill_between(arm.steps, bands[:, 0], bands[:, 1], color=style["color"], alpha=0.12)
    ax.axhline(threshold_mm, color="k", ls=":", lw=0.8, label=f"{threshold_mm:g} mm")
    ax.set(
        xlabel="plant steps",
        ylabel="steady-state error (mm)",
        yscale="log",
        title="Sample complexity: evaluation error vs plant steps (fig. 4.13)",
    )
    _legend(ax, many)
    return save_figure(figure, path)


ROLLOUT_PLOTS = {
    "last": ("last_rollout.npz", "Last rollouts (fig. 4.14)"),
    "best": ("best_rollout.npz", "Rollouts of the best evaluated policies (fig. 4.16)"),
}
"""Which rollout of a trial a plot shows: the final policy's, or the best evaluated one's."""


def plot_rollouts(folder: Path, arms: dict[str, ArmSummary], path: Path, kind: str = "last") -> Path:
    """Distance to the goal during each arm's ``kind`` rollout (:data:`ROLLOUT_PLOTS`), seed 0."""
    file_name, title = ROLLOUT_PLOTS[kind]
    figure, ax, many = _figure_for(arms)
    styles = arm_styles(list(arms))
    for name in arms:
        rollout_file = folder / "trials" / f"{name}-seed0" / file_name
        if rollout_file.exists():
            with np.load(rollout_file) as data:
                error = np.linalg.norm(data["positions_mm"] - data["reference_mm"], axis=1)
            ax.plot(np.arange(len(error)) / TRACKER_RATE_HZ, error, **styles[name], label=name)
    ax.set(xlabel="time (s)", ylabel="distance to goal (mm)", yscale="log", title=title)
    _legend(ax, many)
    return save_figure(figure, path)


def shown_rollouts(results: list[dict]) -> dict[str, dict]:
    """Per arm, what the rollout plots show (seed 0): its last rollout's metrics, its best
    rollout's and the evaluation the best policy came from (the report's captions)."""
    return {
        r["arm"]: {key: r[key] for key in ("final_rollout", "best_rollout", "best_evaluation") if key in r}
        for r in results
        if r["seed"] == 0
    }


def _legend(ax, many: bool) -> None:
    """Legend inside for a few arms, beside the axes for many; a light grid."""
    if many:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")


def run_study(
    config: StudyConfig,
    folder: Path,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> dict:
    """Run (or finish) every trial, then write ``study.json`` and the plots into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "study_config.json", config.to_dict())
    results = run_trials(trial_specs(config, folder), executor, workers, address, progress)
    arms = summarise(results, config)
    rng = np.random.default_rng(0)
    figures = {name: arm.metrics(rng, config.steps) for name, arm in arms.items()}
    payload = {
        "threshold_mm": config.threshold_mm,
        "budget_steps": config.steps,
        "arms": figures,
        "verdicts": verdicts(arms, figures),
        "curves": {
            name: {"steps": arm.steps.tolist(), "scores_mm": arm.scores.tolist()}
            for name, arm in arms.items()
        },
        "plots": {
            "learning_curves": str(
                plot_learning_curves(arms, folder / "learning_curves.png", config.threshold_mm, rng)
            ),
            "last_rollouts": str(plot_rollouts(folder, arms, folder / "last_rollouts.png", "last")),
            "best_rollouts": str(plot_rollouts(folder, arms, folder / "best_rollouts.png", "best")),
        },
        "shown_rollouts": shown_rollouts(results),
    }
    write_json_atomic(folder / "study.json", payload)
    return payload
