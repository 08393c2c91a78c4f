"""The reach floor (:mod:`tdcr.plant.reach`): the search finds a tip the twin can be held at,
and a goal beyond the backbone's length stays at least that far away."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.plant import TwinConfig
from tdcr.plant.reach import command_grid, reach_floor, settled_distance_mm
from tdcr.plant.twin import settled_positions_mm


def test_command_grid_holds_every_point_once_first_motor_slowest():
    grid = command_grid(2, 3)
    assert grid.shape == (9, 2)
    np.testing.assert_array_equal(grid[:3], [[-1, -1], [-1, 0], [-1, 1]])
    assert len({tuple(row) for row in command_grid(4, 3)}) == 81


def test_reach_floor_finds_a_held_tip():
    """The settled tip of (3, -2) mm is reachable: from the three best of a 5 × 5 grid (steps of
    4 mm, none at the command; one start is not enough: from the best grid point alone the
    simplex stopped 15.9 mm out), Nelder–Mead closes to within 0.2 mm (xatol 1e-3 of the 8 mm limit is
    0.008 mm of tendon, ~0.07 mm of tip at ~9 mm of tip per mm); the reported tip is the one the
    reported command settles at, and the floor its distance."""
    twin = TwinConfig()
    goal = settled_positions_mm(twin, (3.0, -2.0))[:3]
    start_distance = min(settled_distance_mm(twin, goal, row, 3.0, 0.0) for row in command_grid(2, 5))
    found = reach_floor(twin, goal, grid=5, evaluations=60)
    assert start_distance > 5.0  # the grid alone leaves the goal well out
    assert found["floor_mm"] <= 0.2
    np.testing.assert_allclose(found["command"], [3.0 / 8.0, -2.0 / 8.0], atol=0.02)
    assert found["floor_mm"] == pytest.approx(
        np.linalg.norm(np.array(found["settled_mm"][:3]) - goal), abs=1e-9
    )
    assert 25 + 1 < found["holds"] <= 25 + 3 * 60 + 1  # the grid, the searches, one to read the tip


def test_a_goal_beyond_the_backbone_stays_that_far():
    """The tip stays within the backbone's 200 mm of its base at the origin, so a goal 300 mm
    above the base is at least 100 mm from any settled tip; the search from the neutral command
    returns no worse than its start (the neutral tip at z = -200 mm: 500 mm away)."""
    found = reach_floor(
        TwinConfig(), np.array([0.0, 0.0, 300.0]), hold_s=1.0, evaluations=6, initial=np.zeros((1, 2))
    )
    assert 100.0 <= found["floor_mm"] <= 500.0 + 1e-6
    assert np.all(np.abs(found["command"]) <= 1.0)
