"""Steady states of the plant over a grid of tendon commands (thesis fig. 3.10)."""

from __future__ import annotations

import csv
import io
import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr.io import write_text_atomic
from tdcr.plant.interface import Plant
from tdcr.plant.safety import safe_plant

SWEEP_COLUMNS = ("a_mm", "b_mm", "x_mm", "y_mm", "z_mm", "valid_samples")
"""The columns of a single-section plant's sweep CSV (motors A, B; tip x, y, z)."""


def sweep_columns(command_names: tuple[str, ...], output_names: tuple[str, ...]) -> tuple[str, ...]:
    """The CSV columns for a plant's channels: each motor's and each tracked coordinate's name
    in lower case with ``_mm``, then ``valid_samples`` (:data:`SWEEP_COLUMNS` for A, B / x, y, z)."""
    return (*(f"{name.lower()}_mm" for name in (*command_names, *output_names)), "valid_samples")


@dataclass
class SteadyStateSweep:
    """Mean tracked position at each grid point (rows ordered with the first motor slowest)."""

    a_mm: np.ndarray
    """The levels of the grid on every motor's axis (mm), named for the first motor."""
    b_mm: np.ndarray
    """The same levels (the grid is square; kept for the single-section plots and callers)."""
    positions_mm: np.ndarray
    """Shape (points, outputs): every tracked coordinate (tip x, y, z first)."""
    valid_samples: np.ndarray
    safety: dict = field(default_factory=dict)
    """The safety layer's config the sweep ran under (:meth:`SafePlant.description`)."""
    command_names: tuple[str, ...] = ("A", "B")
    """The plant's motors: the grid has ``len(a_mm) ** len(command_names)`` points."""
    output_names: tuple[str, ...] = ("x", "y", "z")
    """The plant's tracked coordinates, the columns of ``positions_mm``."""

    @property
    def commands_mm(self) -> np.ndarray:
        """Shape (points, motors): the command of each grid point, in row order."""
        return np.array(list(itertools.product(self.a_mm, repeat=len(self.command_names))))

    def to_csv(self, path: Path) -> None:
        """Write one row per grid point with the columns of :func:`sweep_columns` (for a
        single-section plant :data:`SWEEP_COLUMNS`)."""
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(sweep_columns(self.command_names, self.output_names))
        for command, position, count in zip(
            self.commands_mm, self.positions_mm, self.valid_samples, strict=True
        ):
            writer.writerow([*(f"{v:.4f}" for v in (*command, *position)), int(count)])
        write_text_atomic(Path(path), buffer.getvalue())


def steady_state_sweep(
    plant: Plant,
    n_per_axis: int = 5,
    extent: float = 1.0,
    settle_s: float = 3.0,
    average_s: float = 0.5,
    progress: bool = False,
) -> SteadyStateSweep:
    """Reset, ramp to each command of an ``n^m`` grid over ±extent·limit (m motors: n × n for
    one section, n⁴ for two), settle, average.

    Uses only the :class:`Plant` protocol (through the safety layer) and tracked (valid)
    readings, so it runs on a bench as well as on the twin. A point with no valid reading in
    the averaging window, or a safe stop, raises rather than inventing a position.
    """
    if n_per_axis < 2:
        raise ValueError(f"n_per_axis must be >= 2. Got {n_per_axis}")
    if not 0 < extent <= 1:
        raise ValueError(f"extent must lie in (0, 1]. Got {extent}")
    plant = safe_plant(plant)
    limits = plant.limits
    channels = limits.channels
    levels = np.linspace(-extent * limits.tendon_limit_mm, extent * limits.tendon_limit_mm, n_per_axis)
    ramp_steps = round(2.0 * limits.rate_hz)
    average_steps = max(1, round(average_s * limits.rate_hz))
    positions, counts = [], []
    grid = list(itertools.product(levels, repeat=channels.n_commands))
    for point in tqdm(grid, desc="sweep", disable=not progress, unit="point"):
        where = ", ".join(f"{v:.2f}" for v in point)
        plant.reset()
        stops = plant.stops
        target = np.array(point)
        for k in range(1, ramp_steps + 1):
            plant.step(target * k / ramp_steps)
        plant.hold(target, settle_s)
        valid = [r.position_mm for r in (plant.step(target) for _ in range(average_steps)) if r.valid]
        plant.refuse_stops_since(stops, f"sweep point ({where}) mm")
        if not valid:
            raise RuntimeError(f"no valid tracker reading while settled at command ({where}) mm")
        positions.append(np.mean(valid, axis=0))
        counts.append(len(valid))
    return SteadyStateSweep(
        levels,
        levels.copy(),
        np.array(positions),
        np.array(counts),
        plant.description(),
        channels.command_names,
        channels.output_names,
    )
