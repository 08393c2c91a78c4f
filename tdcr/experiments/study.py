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

import numpy as np

from tdcr.envs.tasks import EPISODE_STEPS
from tdcr.errors import TdcrError, refuse_unknown_keys
from tdcr.experiments.statistics import ArmSummary, area_under_curve, steps_to_threshold, verdicts
from tdcr.experiments.study_plots import plot_learning_curves, plot_rollouts
from tdcr.experiments.trials import changed_trials, refuse_changed, run_trials
from tdcr.io import write_json_atomic
from tdcr.policies.setup import RunSpec
from tdcr.sac.config import SacConfig, WarmStartConfig, as_tuple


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
    checkpoint_every: int = 5000
    """Plant steps between a trial's checkpoints (model, replay buffer, RNGs, the twin's
    state), from which a rerun of the study resumes an interrupted trial bit-exactly; 0: no
    checkpoints, an interrupted trial starts again from step 0."""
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
            "checkpoint_every": self.checkpoint_every,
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
                    "checkpoint_every": config.checkpoint_every,
                }
            )
    return trials


def check_trial_files(trials: list[dict[str, Any]]) -> None:
    """Read every policy, guide and prior-data file the trials name, once each, before anything
    is written: a damaged one is refused in one line, not in a trial with its progress bar open."""
    from tdcr.policies.demonstrations import Demonstrations
    from tdcr.policies.policy_file import PolicyFile, load_controller

    readers = {"init": PolicyFile, "guide": load_controller}
    checked: set[tuple[str, str]] = set()
    for trial in trials:
        files = [(kind, trial[kind]) for kind in readers if trial[kind]]
        files += [("prior_data", path) for path in trial["warm"].get("prior_data", ())]
        for kind, path in files:
            if (kind, path) not in checked:
                checked.add((kind, path))
                readers.get(kind, Demonstrations.from_parquet)(Path(path))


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
            [r["best_rollout"] for r in trials if "best_rollout" in r],
        )
    return arms


def shown_rollouts(results: list[dict]) -> dict[str, dict]:
    """Per arm, what the rollout plots show (seed 0): its last rollout's metrics, its best
    rollout's and the evaluation the best policy came from (the report's captions)."""
    return {
        r["arm"]: {key: r[key] for key in ("final_rollout", "best_rollout", "best_evaluation") if key in r}
        for r in results
        if r["seed"] == 0
    }


def run_study(
    config: StudyConfig,
    folder: Path,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    replace_changed: bool = False,
) -> dict:
    """Run (or finish) every trial, then write ``study.json`` and the plots into ``folder``.

    A trial folder holding a trial run with other options or inputs is refused, or with
    ``replace_changed`` run again (:func:`tdcr.experiments.trials.run_trials`)."""
    folder = Path(folder)
    trials = trial_specs(config, folder)
    check_trial_files(trials)
    if not replace_changed:  # before study_config.json is rewritten
        refuse_changed(changed_trials(trials))
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "study_config.json", config.to_dict())
    results = run_trials(trials, executor, workers, address, progress, replace_changed)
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
