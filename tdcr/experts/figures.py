"""Plots of the expert stage (thesis figs. 3.10 and 4.5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.experts.trajectories import ExpertSet
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plotting import new_figure, save_figure


def plot_points(experts: ExpertSet, path: Path, plant_mm: np.ndarray | None = None) -> Path:
    """The target points (model steady states), front and side view, over the plant's measured
    steady states (grey) when given (fig. 3.10)."""
    figure, axes = new_figure(1, 2, width_in=10)
    for ax, (h, name) in zip(axes, ((0, "front"), (1, "side")), strict=True):
        if plant_mm is not None:
            ax.scatter(plant_mm[:, h], plant_mm[:, 2], s=14, color="0.7", label="plant (measured)")
        ax.scatter(
            experts.points_mm[:, h], experts.points_mm[:, 2], s=40, color="C0", label="model steady states"
        )
        for k, (x, z) in enumerate(experts.points_mm[:, [h, 2]]):
            ax.annotate(str(k), (x, z), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set(xlabel=f"tip {'xy'[h]} (mm)", ylabel="tip z (mm)", title=f"Target points, {name} view")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return save_figure(figure, path)


def plot_pair(experts: ExpertSet, start: int, goal: int, path: Path) -> Path:
    """The trajectories of one pair (fig. 4.5): path in x–z and each coordinate over time."""
    chosen = np.nonzero((experts.start == start) & (experts.goal == goal))[0]
    figure, axes = new_figure(1, 2, width_in=11)
    t = np.arange(1, experts.config.horizon + 1) / TRACKER_RATE_HZ
    for k in chosen:
        label = f"trajectory {experts.round[k] + 1}: cost {experts.tracking_cost[k]:.2f}"
        axes[0].plot(experts.positions_mm[k, :, 0], experts.positions_mm[k, :, 2], marker=".", label=label)
        axes[1].plot(
            t, np.linalg.norm(experts.positions_mm[k] - experts.points_mm[goal], axis=1), label=label
        )
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].scatter(*experts.points_mm[[start, goal]][:, [0, 2]].T, color="k", zorder=3)
    axes[0].set(
        xlabel="tip x (mm)", ylabel="tip z (mm)", title=f"Expert trajectories {start} → {goal} (fig. 4.5)"
    )
    axes[1].set(xlabel="time (s)", ylabel="distance to goal (mm)")
    axes[0].legend(fontsize=8)
    return save_figure(figure, path)
