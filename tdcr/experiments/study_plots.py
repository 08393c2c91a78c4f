"""The study's plots: learning curves over seeds (fig. 4.13) and each arm's rollouts
(figs. 4.14, 4.16), one colour per arm in every plot."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from tdcr.experiments.statistics import ArmSummary, bootstrap_ci
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plotting import new_figure, save_figure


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
                reference = data["reference_mm"]  # the tip's coordinates, which lead the positions
                error = np.linalg.norm(data["positions_mm"][:, : reference.shape[1]] - reference, axis=1)
            ax.plot(np.arange(len(error)) / TRACKER_RATE_HZ, error, **styles[name], label=name)
    ax.set(xlabel="time (s)", ylabel="distance to goal (mm)", yscale="log", title=title)
    _legend(ax, many)
    return save_figure(figure, path)


def _legend(ax, many: bool) -> None:
    """Legend inside for a few arms, beside the axes for many; a light grid."""
    if many:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
