"""The command grid whose steady states are the task points (NumPy only: the CLI reads its
defaults without importing PyTorch)."""

from __future__ import annotations

import itertools
import math

import numpy as np

GRID_POINTS = 3
"""Points per motor of the command grid whose steady states are the target points (the
endoscope's 3 × 3 = 9, thesis fig. 3.10a)."""
GRID_EXTENT = 0.5
"""Fraction of the tendon limit that grid spans (the thesis kept away from the workspace edge).
The one definition of the task points: the experts' points and the global task's start and
goal points (on the model and on the plant) come from the same grid, as in the thesis (the
global policy trains on "the list of known state/action combinations shown in figure 3.10a",
§3.5.2; on the plant the commands were "chosen similarly", §3.5.4)."""


def points_per_motor(points_for_two: int, n_commands: int) -> int:
    """Points per motor of a command grid sized for a two-motor robot (``points_for_two``²
    points): ⌈points_for_two^(2/n)⌉ for n motors, so a grid costs about as many points
    whatever the robot (two sections, 4 motors: 5 → 3, 3 → 2), never fewer than 2 per motor
    when the two-motor grid has more than one point."""
    if points_for_two <= 1:
        return points_for_two
    return max(2, math.ceil(points_for_two ** (2 / n_commands) - 1e-9))


def command_grid(points_per_axis: int, extent: float, limit_mm: float, n_commands: int) -> np.ndarray:
    """The grid of constant commands (k^``n_commands``, n_commands) mm over
    ±``extent``·``limit_mm`` per motor (row-major: the first motor slowest, e.g. the
    endoscope's A slow, B fast; one point at zero for ``points_per_axis`` = 1).
    ``points_per_axis`` is a two-motor robot's; a robot of n motors gets k =
    :func:`points_per_motor` (about as many points: the two-section robot's
    4 motors get 2 each for the endoscope's 3, 16 points for 9)."""
    k = points_per_motor(points_per_axis, n_commands)
    levels = np.linspace(-extent, extent, k) * limit_mm if k > 1 else np.zeros(1)
    return np.array(list(itertools.product(levels, repeat=n_commands)))
