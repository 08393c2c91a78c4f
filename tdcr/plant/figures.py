"""Plots of the twin's fidelity report and static sweep (thesis figs. 3.8, 3.10, 4.1, 4.4).

Motors are labelled with the plant's channel names (A, B for one section; A1, B1, A2, B2 for
two), from the result or the :class:`~tdcr.plant.interface.Channels` passed in.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from tdcr.plant.characterise import Characterisation, CreepExperiment, HysteresisLoop, StaticMap
from tdcr.plant.correlation import CrossCorrelation
from tdcr.plant.dropouts import DropoutStatistics
from tdcr.plant.interface import Channels
from tdcr.plant.step_response import StepResponse
from tdcr.plant.sweep import SteadyStateSweep
from tdcr.plotting import new_figure, save_figure

AXES = "xyz"


def plot_static_map(result: StaticMap, path: Path) -> Path:
    figure, ax = new_figure()
    for i, axis in enumerate(AXES):
        ax.plot(result.commands_mm, result.positions_mm[:, i], marker="o", label=f"tip {axis}")
    ax.set(
        xlabel=f"tendon {result.metrics()['pair']} displacement (mm)",
        ylabel="tip position (mm)",
        title="Static map (ramped, 3 s settle per level)",
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_cross_correlation(result: CrossCorrelation, path: Path) -> Path:
    """Autocorrelation of each output and cross-correlation of each command with each output
    (fig. 3.8), labelled with the channels' names; the plant's lag marked."""
    figure, (auto, cross) = new_figure(1, 2, width_in=10)
    for j, output in enumerate(result.output_names):
        auto.plot(result.lags, result.autocorrelation[j], label=output)
    auto.set(xlabel="lag (samples)", ylabel="autocorrelation", title="Output autocorrelation")
    for i, command in enumerate(result.command_names):
        for j, output in enumerate(result.output_names):
            cross.plot(result.lags, result.correlation[i, j], label=f"{command}→{output}")
    main = f"{result.command_names[0]}→{result.output_names[result.main_output(0)]}"
    peak = result.plant_lag()
    cross.axvline(peak, color="k", ls="--", lw=0.8, label=f"peak {main}: {peak}")
    cross.set(xlabel="lag (samples)", ylabel="cross-correlation", title="Command → output (fig. 3.8)")
    for ax in (auto, cross):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_step_response(result: StepResponse, path: Path, motor_name: str = "A") -> Path:
    figure, ax = new_figure()
    ax.plot(result.times_s, result.positions_mm[:, 0], label="tip x")
    label = f"step of {motor_name}: {result.step_mm} mm"
    ax.axvline(result.step_time_s, color="k", ls=":", lw=0.8, label=label)
    figures = result.metrics()
    ax.set(
        xlabel="time (s)",
        ylabel="tip x (mm)",
        title=f"Step response: overshoot {figures['overshoot_percent']:.0f} %, "
        f"ζ ≈ {figures['damping_ratio'] or float('nan'):.2f}",
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_hysteresis(result: HysteresisLoop, path: Path, motor_name: str = "A") -> Path:
    figure, ax = new_figure()
    u = result.commands_mm[result.cycle]
    figures = result.metrics()
    ax.plot(
        u,
        result.x_with_friction_mm[result.cycle],
        marker=".",
        label=f"with friction: area {figures['loop_area_with_friction_mm2']:.0f} mm²",
    )
    ax.plot(
        u,
        result.x_without_friction_mm[result.cycle],
        marker=".",
        label=f"without: area {figures['loop_area_without_friction_mm2']:.1f} mm²",
    )
    ax.set(
        xlabel=f"tendon {motor_name} displacement (mm)",
        ylabel="settled tip x (mm)" if motor_name == "A" else f"settled tip along {motor_name}'s pull (mm)",
        title="Quasi-static loop (creep off)",
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_creep(result: CreepExperiment, path: Path) -> Path:
    figure, ax = new_figure()
    markers = {"creep_only": "o", "no_creep": "s", "full_twin": "^"}
    for run, (before, after) in result.rests_mm.items():
        shift = CreepExperiment.shift(before, after)
        ax.scatter(before[:, 0], before[:, 1], marker=markers[run], facecolors="none", edgecolors="C0")
        ax.scatter(
            after[:, 0],
            after[:, 1],
            marker=markers[run],
            color="C3",
            label=f"{run.replace('_', ' ')}: shift {shift:.2f} mm",
        )
    ax.ticklabel_format(useOffset=False)
    ax.set(
        xlabel="rest x (mm)",
        ylabel="rest y (mm)",
        title=f"Rest positions before (open) / after (filled) a {result.hold_s / 3600:.1f} h hold (fig. 4.1)",
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_dropouts(result: DropoutStatistics, path: Path) -> Path:
    rates, counts = result.rates()
    edges = result.bin_edges_m_s2
    labels = [f"{lo:g}–{hi:g}" for lo, hi in itertools.pairwise(edges)]
    figure, ax = new_figure()
    ax.bar(labels, np.nan_to_num(rates) * 100)
    for k, count in enumerate(counts):
        ax.annotate(f"n={count}", (k, np.nan_to_num(rates[k]) * 100), ha="center", va="bottom", fontsize=7)
    ax.set(
        xlabel="tip acceleration (m/s²)",
        ylabel="invalid readings (%)",
        title=f"Tracker dropouts: {100 * result.invalid.mean():.1f} % overall",
    )
    ax.grid(alpha=0.3, axis="y")
    return save_figure(figure, path)


def plot_characterisation(result: Characterisation, folder: Path) -> dict[str, Path]:
    """Write every fidelity plot into ``folder``; returns name → path."""
    folder = Path(folder)
    motor = _command_names(result.channels)[0]
    return {
        "static_map": plot_static_map(result.static_map, folder / "static_map.png"),
        "cross_correlation": plot_cross_correlation(
            result.cross_correlation, folder / "cross_correlation.png"
        ),
        "step_response": plot_step_response(result.step_response, folder / "step_response.png", motor),
        "hysteresis": plot_hysteresis(result.hysteresis, folder / "hysteresis_loop.png", motor),
        "creep": plot_creep(result.creep, folder / "creep.png"),
        "dropouts": plot_dropouts(result.dropouts, folder / "dropouts.png"),
    }


def _command_names(channels: Channels | None) -> tuple[str, ...]:
    return ("A", "B") if channels is None else channels.command_names


def plot_sweep(result: SteadyStateSweep, path: Path) -> Path:
    """Front (x–z) and side (y–z) view of the tip's steady states over the command grid
    (fig. 3.10): grid lines along each motor for two motors, the points alone for more."""
    figure, (front, side) = new_figure(1, 2, width_in=10)
    tip = result.positions_mm[:, :3]
    two_motors = len(result.command_names) == 2
    grid = tip.reshape(len(result.a_mm), len(result.b_mm), 3) if two_motors else None
    for view, (h, title) in ((front, (0, "front view")), (side, (1, "side view"))):
        if grid is not None:
            for i in range(grid.shape[0]):
                view.plot(grid[i, :, h], grid[i, :, 2], color="C0", lw=0.8)
            for j in range(grid.shape[1]):
                view.plot(grid[:, j, h], grid[:, j, 2], color="C1", lw=0.8)
        view.scatter(tip[:, h], tip[:, 2], s=8, color="k")
        motors = ", ".join(result.command_names)
        view.set(
            xlabel=f"tip {AXES[h]} (mm)", ylabel="tip z (mm)", title=f"Steady states over {motors}, {title}"
        )
        view.set_aspect("equal", adjustable="datalim")
        view.grid(alpha=0.3)
    return save_figure(figure, path)
