"""How close the twin's settled tip gets to a point: the reach floor.

A held command settles the tip somewhere; the reach floor of a goal is the smallest distance
any held command within the tendon limits leaves between the settled tip and the goal. No
controller's steady state beats it by more than stiction and hysteresis allow (the closed loop
approaches along another path), so a controller error near its goal's floor is the robot's,
not the controller's (issue 28's payloads, issue 23's skew sine on two sections).

The distance has local minima (the settled tips form a curved surface for two motors, a bent
volume for four), so the search starts from several points; the floor it returns is an upper
bound of the true one.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

from tdcr.plant.config import TwinConfig
from tdcr.plant.sections import twin_channels
from tdcr.plant.twin import settled_positions_mm


def settled_at(config: TwinConfig, fraction: Sequence[float], hold_s: float, average_s: float) -> np.ndarray:
    """The tracked coordinates of a fresh twin of ``config`` settled at ``fraction`` of the
    tendon limit on every motor (:func:`~tdcr.plant.twin.settled_positions_mm` over ``hold_s``,
    averaged over ``average_s``)."""
    command = tuple(float(v) * config.tendon_limit_mm for v in fraction)
    return settled_positions_mm(config, command, hold_s, average_s=average_s)


def settled_distance_mm(
    config: TwinConfig, goal_mm: np.ndarray, fraction: Sequence[float], hold_s: float, average_s: float
) -> float:
    """Distance (mm) from ``goal_mm`` (the tip's first coordinates) to :func:`settled_at`'s tip."""
    settled = settled_at(config, fraction, hold_s, average_s)
    return float(np.linalg.norm(settled[: len(goal_mm)] - goal_mm))


def command_grid(n_commands: int, points_per_motor: int) -> np.ndarray:
    """Every point of a grid of ``points_per_motor`` fractions in [-1, 1] per motor
    (``points_per_motor`` ** ``n_commands`` rows, the first motor slowest)."""
    axis = np.linspace(-1.0, 1.0, points_per_motor)
    return np.array(list(itertools.product(axis, repeat=n_commands)))


def reach_floor(
    config: TwinConfig,
    goal_mm: np.ndarray,
    hold_s: float = 3.0,
    average_s: float = 0.0,
    grid: int = 7,
    evaluations: int = 40,
    starts: int = 3,
    initial: np.ndarray | None = None,
) -> dict:
    """The held command closest to ``goal_mm`` on ``config``'s twin and its distance.

    Nelder–Mead over the command (fractions of the tendon limit, within ±1), at most
    ``evaluations`` holds of ``hold_s`` per search, from each row of ``initial`` or, without
    it, from the ``starts`` best points of a grid of ``grid`` fractions per motor (``grid`` **
    motors holds: 49 for one section, 2,401 for two at the default). Returns ``floor_mm``, the
    ``command`` (fractions), the ``settled_mm`` tracked coordinates it holds the twin at and the
    ``holds`` simulated."""
    goal = np.asarray(goal_mm, dtype=float)

    def distance(fraction: np.ndarray) -> float:
        return settled_distance_mm(config, goal, fraction, hold_s, average_s)

    holds = 0
    if initial is None:
        points = command_grid(twin_channels(config).n_commands, grid)
        initial = points[np.argsort([distance(point) for point in points])[:starts]]
        holds = len(points)
    initial = np.atleast_2d(np.asarray(initial, dtype=float))
    options = {"maxfev": evaluations, "xatol": 1e-3, "fatol": 1e-3}
    bounds = [(-1.0, 1.0)] * initial.shape[1]
    searches = [
        minimize(distance, start, method="Nelder-Mead", bounds=bounds, options=options) for start in initial
    ]
    best = min(searches, key=lambda found: found.fun)
    return {
        "floor_mm": float(best.fun),
        "command": [float(v) for v in best.x],
        "settled_mm": settled_at(config, best.x, hold_s, average_s).tolist(),
        "holds": holds + 1 + sum(found.nfev for found in searches),
    }
