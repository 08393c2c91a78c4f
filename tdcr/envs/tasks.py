"""Tasks: where each episode starts and which goal it pursues (the plant knows none of this).

A task says, per episode, which tendon command the robot starts from (``None``: neutral)
and the goal at every step, plus the reward's per-axis weights. A goal is a point of the tip
(the first sensor: the plant's ``goal_width`` leading outputs); the env checks that it fits.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from tdcr.errors import TdcrError

EPISODE_STEPS = 200
"""Steps per training episode (thesis §3.5.1: 5 s at the 40 Hz tracker rate)."""


class Task(abc.ABC):
    """Start and goals of an episode."""

    reward_weights: np.ndarray
    """Per-axis weights of the distance in the reward, one per goal coordinate (all 1:
    plain −‖x − x_d‖)."""
    episode_steps: int = EPISODE_STEPS
    """Steps per episode (200 = 5 s at 40 Hz); the env truncates there (never terminates)."""

    @abc.abstractmethod
    def reset(self, rng: np.random.Generator) -> np.ndarray | None:
        """Start a new episode; return the tendon command to start from (``None``: neutral)."""

    @abc.abstractmethod
    def goal_mm(self, step: int) -> np.ndarray:
        """Goal tip position (mm) at ``step`` of the current episode."""


def _weights(values, goal: np.ndarray) -> np.ndarray:
    """The reward weights ``values`` (None: all 1), one per coordinate of the goal ``goal``."""
    width = np.shape(goal)[-1]
    weights = np.ones(width) if values is None else np.asarray(values, dtype=float)
    if weights.shape != (width,) or np.any(weights < 0) or not np.any(weights > 0):
        raise TdcrError(
            f"reward weights must be {width} non-negative numbers (one per goal coordinate), not all 0. "
            f"Got {values!r}"
        )
    return weights


@dataclass
class LocalTask(Task):
    """From the neutral pose (or a given start command) to one fixed goal (thesis: local policy)."""

    goal: np.ndarray
    reward_weights: np.ndarray | None = None
    """One per goal coordinate; None: all 1."""
    episode_steps: int = EPISODE_STEPS
    start_command: np.ndarray | None = None
    """Tendon command to start from (``None``: neutral), e.g. to replay a demonstration."""

    def __post_init__(self) -> None:
        self.goal = np.asarray(self.goal, dtype=float)
        self.reward_weights = _weights(self.reward_weights, self.goal)

    def reset(self, rng: np.random.Generator) -> np.ndarray | None:
        return None if self.start_command is None else np.asarray(self.start_command, dtype=float)

    def goal_mm(self, step: int) -> np.ndarray:
        return self.goal


@dataclass
class GlobalTask(Task):
    """Start and goal drawn each episode from known (command, position) pairs; may coincide.

    The start is reached by applying that pair's tendon command (thesis §3.5.2).
    """

    commands_mm: np.ndarray
    positions_mm: np.ndarray
    """Goals (n, goal_width): where the tip settles at each command."""
    reward_weights: np.ndarray | None = None
    """One per goal coordinate; None: all 1."""
    episode_steps: int = EPISODE_STEPS
    _goal: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.commands_mm = np.asarray(self.commands_mm, dtype=float)
        self.positions_mm = np.asarray(self.positions_mm, dtype=float)
        if len(self.commands_mm) != len(self.positions_mm) or len(self.commands_mm) == 0:
            raise TdcrError("a global task needs as many commands as positions, at least one")
        self.reward_weights = _weights(self.reward_weights, self.positions_mm)
        self._goal = self.positions_mm[0]

    def reset(self, rng: np.random.Generator) -> np.ndarray | None:
        start, goal = rng.integers(len(self.commands_mm), size=2)
        self._goal = self.positions_mm[goal]
        return self.commands_mm[start]

    def goal_mm(self, step: int) -> np.ndarray:
        return self._goal


@dataclass
class TrackTask(Task):
    """Follow a reference trajectory (one goal per step) from the neutral pose."""

    reference_mm: np.ndarray
    """Goals (T, goal_width) mm, one per step."""
    reward_weights: np.ndarray | None = None
    """One per goal coordinate; None: all 1."""
    episode_steps: int = 0

    def __post_init__(self) -> None:
        self.reference_mm = np.asarray(self.reference_mm, dtype=float)
        if self.reference_mm.ndim != 2 or len(self.reference_mm) == 0:
            raise TdcrError(
                f"reference must be (T, goal coordinates) mm. Got shape {self.reference_mm.shape}"
            )
        self.reward_weights = _weights(self.reward_weights, self.reference_mm)
        self.episode_steps = len(self.reference_mm)

    def reset(self, rng: np.random.Generator) -> np.ndarray | None:
        return None

    def goal_mm(self, step: int) -> np.ndarray:
        return self.reference_mm[min(step, len(self.reference_mm) - 1)]
