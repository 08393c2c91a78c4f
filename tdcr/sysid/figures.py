"""Plots of system identification (thesis figs. 3.8, 4.2, 4.3, 4.4, B.1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.plotting import new_figure, save_figure
from tdcr.sysid.repair import ReconstructionCheck
from tdcr.sysid.validate import StepComparison, Validation


def plot_reconstruction_check(check: ReconstructionCheck, path: Path) -> Path:
    """Error of reconstructing removed samples per gap length (fig. 4.2b)."""
    figure, ax = new_figure()
    ax.boxplot(check.errors_mm, tick_labels=[str(int(g)) for g in check.gap_lengths], showfliers=False)
    ax.plot(np.arange(1, len(check.gap_lengths) + 1), [e.mean() for e in check.errors_mm], "o-", label="mean")
    ax.set(
        xlabel="consecutive samples removed",
        ylabel="reconstruction error (mm)",
        title="Gap repair on deliberately removed valid samples (fig. 4.2)",
    )
    ax.axvline(3.5, color="k", ls=":", lw=0.8)
    ax.annotate("recurrence | quadratic", (3.5, ax.get_ylim()[1] * 0.9), ha="center", fontsize=8)
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def within_view(values: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """``values`` clipped to the measured range widened by that range on each side: a model whose
    free run diverges (a short identification's may) runs along the frame instead of breaking
    the axes with numbers near overflow."""
    finite = measured[np.isfinite(measured)]
    low, high = (finite.min(), finite.max()) if finite.size else (-1.0, 1.0)
    span = max(high - low, 1.0)
    with np.errstate(invalid="ignore"):
        return np.clip(np.nan_to_num(values, nan=high + span), low - span, high + span)


def plot_validation(result: Validation, path: Path) -> Path:
    """Measured vs free-run predicted outputs over the validation run (fig. 4.3), one panel each."""
    outputs = result.channels.outputs
    figure, axes = new_figure(len(outputs), 1, width_in=9, height_in=1 + 2 * len(outputs), squeeze=False)
    axes = axes[:, 0]
    for i, (ax, channel) in enumerate(zip(axes, outputs, strict=True)):
        ax.plot(result.time_s, result.measured_mm[:, i], lw=0.8, label="measured")
        ax.plot(result.time_s, within_view(result.predicted_mm[:, i], result.measured_mm[:, i]), lw=0.8,
                label="NARX free run")  # fmt: skip
        repaired = result.repaired
        ax.scatter(
            result.time_s[repaired], result.measured_mm[repaired, i], s=4, color="C3", label="repaired"
        )
        ax.set_ylabel(_label(channel.name, channel.unit))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncols=3)
    axes[0].set_title("Validation run: free-run prediction (fig. 4.3)")
    axes[-1].set_xlabel("time (s)")
    return save_figure(figure, path)


def plot_validation_errors(result: Validation, path: Path) -> Path:
    """Free-run error per output through the validation run (fig. B.1)."""
    outputs = result.channels.outputs
    figure, axes = new_figure(len(outputs), 1, width_in=9, height_in=2 * len(outputs), squeeze=False)
    axes = axes[:, 0]
    errors = result.errors_mm
    times = result.time_s[result.seeds :]
    figures = result.metrics()
    for i, (ax, channel) in enumerate(zip(axes, outputs, strict=True)):
        ax.plot(times, within_view(errors[:, i], result.measured_mm[result.seeds :, i]), lw=0.7)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(_label(f"error {channel.name}", channel.unit))
        ax.set_title(
            f"max {figures['free_run_max_error_percent_of_range'][channel.name]:.1f} % of range, "
            f"mean {figures['free_run_mean_error_mm'][channel.name]:+.2f} {channel.unit}",
            fontsize=8,
        )
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    return save_figure(figure, path)


def plot_step_comparison(result: StepComparison, path: Path) -> Path:
    """Step response of plant and model (fig. 4.4)."""
    figure, ax = new_figure()
    figures = result.metrics()
    for name, response in (("plant", result.plant), ("model", result.model)):
        ax.plot(
            response.times_s,
            response.positions_mm[:, 0],
            label=f"{name}: overshoot {figures[name]['overshoot_percent']:.0f} %",
        )
    first = result.channels.outputs[0]
    ax.set(
        xlabel="time (s)",
        ylabel=_label(first.name, first.unit),
        title="Step response, plant vs NARX (fig. 4.4)",
    )
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)


def _label(name: str, unit: str) -> str:
    return f"{name} ({unit})" if unit else name
