"""Plots of the expert stage (thesis figs. 3.10 and 4.5), in the goal's coordinates (the tip's;
the endoscope's x, y, z: views x–z and y–z)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.experts.trajectories import ExpertSet
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plotting import new_figure, save_figure


def views(width: int) -> list[tuple[int, int]]:
    """(horizontal, vertical) coordinate pairs to draw: each goal coordinate but the last
    against the last (the endoscope's x–z and y–z); a single coordinate against itself."""
    return [(h, width - 1) for h in range(max(1, width - 1))]


def plot_points(
    experts: ExpertSet, path: Path, goal_names: tuple[str, ...], plant_mm: np.ndarray | None = None
) -> Path:
    """The target points (model steady states) in each view of the goal coordinates
    ``goal_names``, over the plant's measured steady states (grey) when given (fig. 3.10)."""
    pairs = views(len(goal_names))
    figure, axes = new_figure(1, len(pairs), width_in=5 * len(pairs), squeeze=False)
    for ax, (h, v) in zip(axes[0], pairs, strict=True):
        if plant_mm is not None:
            ax.scatter(plant_mm[:, h], plant_mm[:, v], s=14, color="0.7", label="plant (measured)")
        ax.scatter(
            experts.points_mm[:, h], experts.points_mm[:, v], s=40, color="C0", label="model steady states"
        )
        for k, (x, z) in enumerate(experts.points_mm[:, [h, v]]):
            ax.annotate(str(k), (x, z), textcoords="offset points", xytext=(4, 4), fontsize=8)
        names = (goal_names[h], goal_names[v])
        ax.set(
            xlabel=f"tip {names[0]} (mm)",
            ylabel=f"tip {names[1]} (mm)",
            title=f"Target points, {'–'.join(names)}",
        )
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    return save_figure(figure, path)


def plot_pair(experts: ExpertSet, start: int, goal: int, path: Path, goal_names: tuple[str, ...]) -> Path:
    """The trajectories of one pair (fig. 4.5): the path in the first goal coordinate against
    the last (the endoscope's x–z) and the distance to the goal over time."""
    chosen = np.nonzero((experts.start == start) & (experts.goal == goal))[0]
    width = len(goal_names)
    h, v = 0, width - 1
    figure, axes = new_figure(1, 2, width_in=11)
    t = np.arange(1, experts.config.horizon + 1) / TRACKER_RATE_HZ
    for k in chosen:
        label = f"trajectory {experts.round[k] + 1}: cost {experts.tracking_cost[k]:.2f}"
        axes[0].plot(experts.positions_mm[k, :, h], experts.positions_mm[k, :, v], marker=".", label=label)
        distance = np.linalg.norm(
            experts.positions_mm[k, :, :width] - experts.points_mm[goal, :width], axis=1
        )
        axes[1].plot(t, distance, label=label)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].scatter(*experts.points_mm[[start, goal]][:, [h, v]].T, color="k", zorder=3)
    axes[0].set(
        xlabel=f"tip {goal_names[h]} (mm)",
        ylabel=f"tip {goal_names[v]} (mm)",
        title=f"Expert trajectories {start} → {goal} (fig. 4.5)",
    )
    axes[1].set(xlabel="time (s)", ylabel="distance to goal (mm)")
    axes[0].legend(fontsize=8)
    return save_figure(figure, path)
