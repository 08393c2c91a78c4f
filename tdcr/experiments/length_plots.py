"""The identification-length study's figure: controller error against **total** plant samples
(identification + learning), with the learning curves of SAC studies on the same axes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tdcr.errors import TdcrError, is_integer, refuse_unknown_keys
from tdcr.io import load_json_object
from tdcr.plotting import new_figure, save_figure

THESIS_POINT = {"samples": 36_000 + 60_000, "error_mm": 5.0}
"""The thesis's result in these terms: 36,000 identification + 60,000 SAC samples to stay
below its 5 mm threshold on the local task (fig. 4.13)."""
LOCAL_TARGET_MM = 1.0
"""Issue 28's target on the local task from at most 2,000 total plant samples."""


def parse_learning(item: str) -> tuple[Path, int | None]:
    """``FILE[=SAMPLES]`` of ``--learning``: a study's ``study.json`` and the identification
    samples its warm-started arms cost (None: read from the pipeline folder it lies in)."""
    path, _, samples = item.partition("=")
    if samples and not samples.isdigit():
        raise TdcrError(f"--learning {item!r}: SAMPLES after '=' is a whole number of plant samples")
    if not Path(path).is_file():
        raise TdcrError(f"--learning {item!r}: no file {path} (give a study's study.json)")
    return Path(path), int(samples) if samples else None


def identification_cost(study: Path, samples: int | None) -> int | None:
    """The identification samples of a study's warm starts: ``samples``, or the
    ``identification_samples`` of the pipeline run that made it (``../pipeline_config.json``)."""
    if samples is not None:
        return samples
    record = study.parent.parent / "pipeline_config.json"
    if not record.exists():
        return None
    value = load_json_object(record).get("profile", {}).get("identification_samples")
    return int(value) if is_integer(value) else None


def from_scratch(arm: dict) -> bool:
    """An arm whose plant samples are all its own: no policy, guide or prior data from a model."""
    return not arm.get("init") and not arm.get("guide") and not arm.get("warm", {}).get("prior_data")


STUDY_KEYS = ("threshold_mm", "budget_steps", "arms", "verdicts", "curves", "plots", "shown_rollouts")
"""The entries of a study's ``study.json`` (:func:`tdcr.experiments.study.run_study`)."""


def study_curves(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A ``study.json``'s learning curves, checked: per arm, increasing whole plant steps and a
    finite score per seed and step."""
    study = load_json_object(path)
    refuse_unknown_keys(study, STUDY_KEYS, f"{path}: unknown entries")
    curves = study.get("curves")
    if not isinstance(curves, dict) or not curves:
        raise TdcrError(
            f"{path}: no learning curves ('curves': arm → steps, scores_mm); give a study's study.json"
        )
    checked = {}
    for name, curve in curves.items():
        try:
            steps = np.asarray(curve["steps"], dtype=float)
            scores = np.asarray(curve["scores_mm"], dtype=float)
        except (KeyError, TypeError, ValueError):
            steps = scores = np.zeros(0)
        fits = steps.ndim == 1 and len(steps) > 0 and scores.ndim == 2 and scores.shape[1:] == steps.shape
        fits = fits and bool(
            np.all(np.isfinite(scores)) and np.all(steps % 1 == 0) and np.all(np.diff(steps) > 0)
        )
        if not fits:
            raise TdcrError(
                f"{path}: arm {name!r}: a curve is increasing whole 'steps' and finite 'scores_mm', "
                "one row per seed of one score per step; give a study's study.json"
            )
        checked[name] = (steps, scores)
    return checked


def learning_curves(learning: list[tuple[Path, int | None]]) -> dict[str, dict[str, Any]]:
    """Per arm of each study (``label: {total_samples, mean_mm, offset, seeds}``): its mean
    evaluation error over seeds against identification + plant steps. A warm-started arm's
    offset is its study's identification cost, which must then be known (the arms are read
    from ``study_config.json`` beside it)."""
    curves = {}
    for path, samples in learning:
        arms_config = load_json_object(path.parent / "study_config.json").get("arms")
        if not isinstance(arms_config, dict) or not all(isinstance(a, dict) for a in arms_config.values()):
            raise TdcrError(f"{path.parent / 'study_config.json'}: 'arms' is an object of arm objects")
        cost = identification_cost(path, samples)
        for name, (steps, scores) in study_curves(path).items():
            scratch = from_scratch(arms_config.get(name, {}))
            if not scratch and cost is None:
                raise TdcrError(
                    f"{path}: arm {name!r} is warm-started from a model: give the identification samples "
                    f"that model cost, --learning {path}=SAMPLES"
                )
            offset = 0 if scratch else cost
            curves[f"{path.parent.name}/{name}"] = {
                "total_samples": (steps + offset).tolist(),
                "mean_mm": scores.mean(axis=0).tolist(),
                "offset": offset,
                "seeds": len(scores),
            }
    return curves


def plot_total_samples(rows: list[dict], curves: dict[str, dict], path: Path) -> Path:
    """Left: the local task's steady-state error (MPC per identification length, mean and 95 %
    CI over seeds; each learning curve; the thesis's point). Right: skew-sine RMS on the plant
    (MPC, and the sim expert where trained) beside the lag bound + 0.7 mm."""
    figure, axes = new_figure(1, 2, width_in=11.0, height_in=4.2)
    left, right = axes
    for excitation in dict.fromkeys(row["excitation"] for row in rows):
        mine = [row for row in rows if row["excitation"] == excitation]
        for ax, key, label in (
            (left, "mpc_local_steady_state_error_mm", f"MPC, {excitation} identification"),
            (right, "mpc_skew_rms_error_mm", f"MPC, {excitation}"),
            (right, "sim_expert_skew_rms_error_mm", f"APG sim expert, {excitation}"),
        ):
            shown = [row for row in mine if key in row]  # a length whose every cell failed has none
            if shown:
                lengths = np.array([row["length"] for row in shown], dtype=float)
                _with_interval(ax, lengths, [row[key] for row in shown], label)
    for label, curve in curves.items():
        total = np.asarray(curve["total_samples"])
        shown = total > 0
        left.plot(total[shown], np.asarray(curve["mean_mm"])[shown], lw=1.0, alpha=0.8, label=f"SAC {label}")
    left.plot(
        THESIS_POINT["samples"], THESIS_POINT["error_mm"], "kv", ms=8, label="thesis: 36k + 60k, < 5 mm"
    )
    left.axhline(LOCAL_TARGET_MM, color="k", ls=":", lw=0.8, label=f"{LOCAL_TARGET_MM:g} mm")
    bound = rows[0]["lag_bound_rms_mm"]
    right.axhline(bound + 0.7, color="k", ls=":", lw=0.8, label=f"lag bound + 0.7 = {bound + 0.7:.2f} mm")
    left.set(ylabel="local task, steady-state error (mm)", yscale="log", title="Error vs total plant samples")
    right.set(ylabel="skew-sine RMS on the plant (mm)", title="Tracking a moving reference")
    for ax in axes:
        ax.set(xscale="log", xlabel="total plant samples (identification + learning)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    return save_figure(figure, path)


def _with_interval(ax, lengths: np.ndarray, figures: list[dict], label: str) -> None:
    mean = np.array([f["mean"] for f in figures])
    low, high = np.array([f["ci95"] for f in figures]).T
    ax.errorbar(lengths, mean, yerr=[mean - low, high - mean], marker="o", ms=4, capsize=3, label=label)
