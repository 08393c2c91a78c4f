"""Test signals for driving a plant: the thesis's random square waves and slow sweeps.

They live with the plant because the twin's fidelity report needs them; system
identification (a later stage) reuses them.
"""

from __future__ import annotations

import numpy as np


def random_square_wave(
    rng: np.random.Generator,
    n_samples: int,
    hold_samples: int = 10,
    amplitude_mm: float = 8.0,
    width: int = 2,
) -> np.ndarray:
    """Independent random-amplitude square waves, one per motor (thesis §3.3.1: two pairs).

    Every ``hold_samples`` samples each of the ``width`` motors (a plant's
    ``channels.n_commands``) gets a new amplitude drawn uniformly from ±``amplitude_mm``.
    Returns an array of shape (n_samples, width) in mm; for ``width=2`` the thesis's signal,
    the same draws as before widths were a parameter.
    """
    if n_samples < 1 or hold_samples < 1 or width < 1:
        raise ValueError(
            f"n_samples, hold_samples and width must be >= 1. Got {n_samples}, {hold_samples}, {width}"
        )
    n_levels = -(-n_samples // hold_samples)
    levels = rng.uniform(-amplitude_mm, amplitude_mm, size=(n_levels, width))
    return np.repeat(levels, hold_samples, axis=0)[:n_samples]


def triangle_levels(amplitude_mm: float, step_mm: float, cycles: int = 1) -> np.ndarray:
    """Quasi-static triangle 0 → +A → -A → +A ... → 0 in increments of ``step_mm``.

    Used for hysteresis loops: each level is held until the robot settles.
    """
    n = round(amplitude_mm / step_mm)
    up = np.linspace(0.0, amplitude_mm, n + 1)
    down = np.linspace(amplitude_mm, -amplitude_mm, 2 * n + 1)[1:]
    back = np.linspace(-amplitude_mm, amplitude_mm, 2 * n + 1)[1:]
    cycle = np.concatenate([down, back])
    return np.concatenate([up, *([cycle] * cycles), down[:n]])
