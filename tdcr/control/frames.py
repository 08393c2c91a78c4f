"""The reach env's observation frame (thesis eq. 3.5, for any widths): how a frame is laid
out, written and read back.

A frame is, in normalised coordinates (0..1 per output between the workspace's bounds):

=========================  ===========  =========
part                       values       range
=========================  ===========  =========
positions                  n_outputs    [-2, 3]
previous action            n_commands   [-1, 1]
unit vector to the goal    goal_width   [-1, 1]
distance to the goal       1            [0, 5]
=========================  ===========  =========

The goal is a point of the first sensor (the tip: the leading ``goal_width`` outputs,
:attr:`tdcr.plant.Channels.goal_width`); further outputs (a sensor at a section joint) are
observed, not steered to. The endoscope (2 commands, tip x, y, z) has the thesis's 9 values.
Every width comes from the plant's or the model's channels (:meth:`FrameLayout.of`), or from
the arrays given (:func:`observation_frames`).

It lives in the control stage, the first that reads observations (MPC rebuilds its delay
line from them); :mod:`tdcr.envs.reach` writes its observations with it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tdcr.errors import TdcrError
from tdcr.plant.coordinates import Workspace
from tdcr.plant.interface import Channels

POSITION_BOUNDS = (-2.0, 3.0)
"""A normalised position may overshoot the static workspace; beyond this it is clipped."""
DISTANCE_BOUNDS = (0.0, 5.0)
"""Range of the normalised distance to the goal."""


class WidthError(TdcrError):
    """Dynamics, a workspace, a policy or a controller made for other widths (commands,
    outputs, goal) than they are used with."""


@dataclass(frozen=True)
class FrameLayout:
    """Where each part of a frame sits, for given widths (see the module docstring)."""

    n_outputs: int
    """Tracked coordinates (positions observed)."""
    n_commands: int
    """Motors (actions)."""
    goal_width: int
    """Leading outputs that a goal has (the tip's coordinates)."""

    def __post_init__(self) -> None:
        widths = (self.n_outputs, self.n_commands, self.goal_width)
        if (
            not all(isinstance(w, int | np.integer) and w >= 1 for w in widths)
            or self.goal_width > self.n_outputs
        ):
            raise ValueError(
                "a frame needs n_outputs, n_commands, goal_width >= 1 and goal_width <= n_outputs. "
                f"Got {widths}"
            )

    @classmethod
    def of(cls, channels: Channels) -> FrameLayout:
        """The layout of a plant's or a model's channels."""
        return layout(channels.n_outputs, channels.n_commands, channels.goal_width)

    @property
    def size(self) -> int:
        """Values per frame."""
        return self.n_outputs + self.n_commands + self.goal_width + 1

    @property
    def positions(self) -> slice:
        return slice(0, self.n_outputs)

    @property
    def action(self) -> slice:
        return slice(self.n_outputs, self.n_outputs + self.n_commands)

    @property
    def direction(self) -> slice:
        start = self.n_outputs + self.n_commands
        return slice(start, start + self.goal_width)

    @property
    def distance(self) -> slice:
        return slice(self.size - 1, self.size)

    @functools.cached_property
    def low(self) -> np.ndarray:
        """Lower bounds of one frame (float32, read-only): the observation space's per frame."""
        return self._bounds(0)

    @functools.cached_property
    def high(self) -> np.ndarray:
        """Upper bounds of one frame (float32, read-only)."""
        return self._bounds(1)

    def _bounds(self, side: int) -> np.ndarray:
        unit = (-1.0, 1.0)[side]
        values = np.concatenate(
            [
                np.full(self.n_outputs, POSITION_BOUNDS[side]),
                np.full(self.n_commands + self.goal_width, unit),
                [DISTANCE_BOUNDS[side]],
            ]
        ).astype(np.float32)
        values.flags.writeable = False
        return values


@functools.cache
def layout(n_outputs: int, n_commands: int, goal_width: int) -> FrameLayout:
    """The (shared) layout of these widths."""
    return FrameLayout(n_outputs, n_commands, goal_width)


def normalise_goal(workspace: Workspace, goal_mm: np.ndarray) -> np.ndarray:
    """Goals (..., goal_width) mm in normalised coordinates: the workspace's leading axes."""
    goal_mm = np.asarray(goal_mm)
    low = workspace.low_mm[: goal_mm.shape[-1]]
    return (goal_mm - low) / (workspace.high_mm[: goal_mm.shape[-1]] - low)


def goal_to_mm(workspace: Workspace, normalised: np.ndarray) -> np.ndarray:
    """Undo :func:`normalise_goal`."""
    width = np.shape(normalised)[-1]
    low = workspace.low_mm[:width]
    return low + np.asarray(normalised) * (workspace.high_mm[:width] - low)


def observation_frames(
    workspace: Workspace, position_mm: np.ndarray, previous_action: np.ndarray, goal_mm: np.ndarray
) -> np.ndarray:
    """Frames (..., size) for positions (..., n_outputs) mm, previous actions (..., n_commands)
    and goals (..., goal_width) mm: the one definition the envs, the batched env and (read
    back) MPC share."""
    previous_action = np.asarray(previous_action, dtype=float)
    goal_mm = np.asarray(goal_mm)
    position = workspace.normalise(position_mm)
    shape = layout(position.shape[-1], previous_action.shape[-1], goal_mm.shape[-1])
    offset = normalise_goal(workspace, goal_mm) - position[..., : shape.goal_width]
    distance = np.sqrt(np.sum(offset * offset, axis=-1, keepdims=True))
    direction = np.divide(offset, distance, out=np.zeros_like(offset), where=distance > 1e-12)
    frame = np.concatenate([position, previous_action, direction, distance], axis=-1)
    return np.clip(frame, shape.low, shape.high).astype(np.float32)


def describe(channels: Channels) -> str:
    """The widths of ``channels`` in words, e.g. ``2 commands (A, B), 3 outputs (x, y, z), goal x, y, z``."""
    goal = channels.output_names[: channels.goal_width]
    return (
        f"{channels.n_commands} commands ({', '.join(channels.command_names)}), {channels.n_outputs} "
        f"outputs ({', '.join(channels.output_names)}), goal {', '.join(goal)}"
    )


def check_widths(made_for: Channels, used_with: Channels, what: str, remedy: str) -> None:
    """Refuse, in one line, ``what`` made for ``made_for``'s widths on dynamics of other widths
    (the names may differ: a policy trained on a model runs on the plant it was identified from)."""
    if FrameLayout.of(made_for) != FrameLayout.of(used_with):
        raise WidthError(
            f"{what} was made for {describe(made_for)}; this one has {describe(used_with)}; {remedy}"
        )


def check_ensemble(members: list[Channels]) -> None:
    """Refuse an ensemble of models (domain randomisation) whose widths differ from the first's."""
    for index, channels in enumerate(members[1:], start=2):
        check_widths(channels, members[0], f"ensemble model {index}", "identify every model on one robot")


def check_workspace(channels: Channels, workspace: Workspace, source: str) -> None:
    """Refuse a workspace with another number of axes than ``channels`` has outputs."""
    axes = np.shape(workspace.low_mm)[-1]
    if axes != channels.n_outputs:
        raise WidthError(
            f"{source}: the workspace has {axes} axes but there are {channels.n_outputs} outputs "
            f"({', '.join(channels.output_names)}); give bounds for each output"
        )
