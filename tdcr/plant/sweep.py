"""Steady states of the plant over a grid of tendon commands (thesis fig. 3.10)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr.io import write_text_atomic
from tdcr.plant.interface import Plant
from tdcr.plant.safety import safe_plant

SWEEP_COLUMNS = ("a_mm", "b_mm", "x_mm", "y_mm", "z_mm", "valid_samples")


@dataclass
class SteadyStateSweep:
    """Mean tracked tip position at each grid point (rows ordered a-major)."""

    a_mm: np.ndarray
    b_mm: np.ndarray
    positions_mm: np.ndarray
    valid_samples: np.ndarray
    safety: dict = field(default_factory=dict)
    """The safety layer's config the sweep ran under (:meth:`SafePlant.description`)."""

    def to_csv(self, path: Path) -> None:
        """Write one row per grid point with the columns of :data:`SWEEP_COLUMNS`."""
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(SWEEP_COLUMNS)
        commands = [(a, b) for a in self.a_mm for b in self.b_mm]
        for (a, b), position, count in zip(commands, self.positions_mm, self.valid_samples, strict=True):
            writer.writerow([f"{a:.4f}", f"{b:.4f}", *(f"{v:.4f}" for v in position), int(count)])
        write_text_atomic(Path(path), buffer.getvalue())


def steady_state_sweep(
    plant: Plant,
    n_per_axis: int = 5,
    extent: float = 1.0,
    settle_s: float = 3.0,
    average_s: float = 0.5,
    progress: bool = False,
) -> SteadyStateSweep:
    """Reset, ramp to each command of an ``n × n`` grid over ±extent·limit, settle, average.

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
    levels = np.linspace(-extent * limits.tendon_limit_mm, extent * limits.tendon_limit_mm, n_per_axis)
    ramp_steps = round(2.0 * limits.rate_hz)
    average_steps = max(1, round(average_s * limits.rate_hz))
    positions, counts = [], []
    grid = [(a, b) for a in levels for b in levels]
    for a, b in tqdm(grid, desc="sweep", disable=not progress, unit="point"):
        plant.reset()
        stops = plant.stops
        target = np.array([a, b])
        for k in range(1, ramp_steps + 1):
            plant.step(target * k / ramp_steps)
        plant.hold(target, settle_s)
        valid = [r.position_mm for r in (plant.step(target) for _ in range(average_steps)) if r.valid]
        plant.refuse_stops_since(stops, f"sweep point ({a:.2f}, {b:.2f}) mm")
        if not valid:
            raise RuntimeError(f"no valid tracker reading while settled at command ({a:.2f}, {b:.2f}) mm")
        positions.append(np.mean(valid, axis=0))
        counts.append(len(valid))
    return SteadyStateSweep(levels, levels.copy(), np.array(positions), np.array(counts), plant.description())
