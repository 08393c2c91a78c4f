"""The command grid whose steady states are the task points (NumPy only: the CLI reads its
defaults without importing PyTorch)."""

from __future__ import annotations

import numpy as np

GRID_POINTS = 3
"""Points per axis of the command grid whose steady states are the target points (3 × 3 = 9,
thesis fig. 3.10a)."""
GRID_EXTENT = 0.5
"""Fraction of the tendon limit that grid spans (the thesis kept away from the workspace edge).
The one definition of the task points: the experts' points and the global task's start and
goal points (on the model and on the plant) come from the same grid, as in the thesis (the
global policy trains on "the list of known state/action combinations shown in figure 3.10a",
§3.5.2; on the plant the commands were "chosen similarly", §3.5.4)."""


def command_grid(points_per_axis: int, extent: float, limit_mm: float) -> np.ndarray:
    """The grid of constant commands (mm) over ±``extent``·``limit_mm`` per tendon (row-major,
    A slow, B fast; one point at zero for ``points_per_axis`` = 1)."""
    levels = np.linspace(-extent, extent, points_per_axis) * limit_mm if points_per_axis > 1 else np.zeros(1)
    return np.array([(a, b) for a in levels for b in levels])
