"""What a plant's signals are: its motors, tendons and tracked coordinates, named, with units.

Every width in tdcr comes from a :class:`Channels` (a plant's ``limits.channels``, a
recording's or a model file's metadata), never from a constant.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

TENDON_NAMES = ("A", "B", "C", "D")
"""The single-section endoscope's tendons: A (+x), B (+y), C (-y), D (-x)."""


@dataclass(frozen=True)
class Channel:
    """One named signal of a plant: a motor command, or one coordinate a tracker reads."""

    name: str
    """Name in files, figures and messages (e.g. ``"A"``, ``"x"``, ``"x_joint"``)."""
    unit: str
    """Unit of its values (e.g. ``"mm"``)."""
    sensor: str = ""
    """For a tracked coordinate: the sensor it belongs to (``"tip"``, ``"joint"``)."""

    def to_dict(self) -> dict[str, str]:
        """JSON-ready form."""
        return {"name": self.name, "unit": self.unit, "sensor": self.sensor}


@dataclass(frozen=True)
class Channels:
    """What a plant's commands, tendons and outputs are: their number, names and units.

    Every width in tdcr comes from here (a plant's :attr:`PlantLimits.channels`) or from the
    data (a recording's or a model file's metadata), never from a constant. The outputs are
    every coordinate the tracker reads, the tip's sensor first: a goal lives in the first
    sensor's coordinates (:attr:`goal_width`), the others (a sensor at a section joint) are
    observed, identified and may be penalised, not steered to.
    """

    commands: tuple[Channel, ...]
    """One per motor; each motor drives an antagonistic tendon pair."""
    tendons: tuple[str, ...]
    """Every tendon, in the order of the displacement and tension arrays of a reading (none
    for a system identified from other signals)."""
    outputs: tuple[Channel, ...]
    """Every tracked coordinate, in the order of a reading's ``position_mm``."""

    def __post_init__(self) -> None:
        for kind in ("commands", "tendons", "outputs"):
            names = [c if isinstance(c, str) else c.name for c in getattr(self, kind)]
            empty = not names and kind != "tendons"  # a system without tendons has none to read
            if empty or len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
                raise ValueError(f"{kind} need one or more distinct names of letters, digits, _. Got {names}")

    @property
    def n_commands(self) -> int:
        return len(self.commands)

    @property
    def n_tendons(self) -> int:
        return len(self.tendons)

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def goal_width(self) -> int:
        """Coordinates of the first sensor (the point steered to a goal): the leading outputs
        whose sensor is the first output's."""
        first = self.outputs[0].sensor
        return next((i for i, c in enumerate(self.outputs) if c.sensor != first), self.n_outputs)

    @property
    def command_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.commands)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.outputs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what recordings and model files store)."""
        return {
            "commands": [c.to_dict() for c in self.commands],
            "tendons": list(self.tendons),
            "outputs": [c.to_dict() for c in self.outputs],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Channels:
        """Undo :meth:`to_dict`; a malformed description is a ValueError saying what is wrong."""
        try:
            return cls(
                commands=tuple(Channel(**c) for c in data["commands"]),
                tendons=tuple(str(t) for t in data["tendons"]),
                outputs=tuple(Channel(**c) for c in data["outputs"]),
            )
        except (KeyError, TypeError, AttributeError) as error:
            raise ValueError(
                "channels must be {commands: [{name, unit, sensor}], tendons: [names], "
                f"outputs: [{{name, unit, sensor}}]}} ({type(error).__name__}: {error})"
            ) from None


def endoscope_channels(sensors: tuple[str, ...] = ("tip",)) -> Channels:
    """The thesis's endoscope: motors A and B (mm) driving the pairs A/D and B/C, and x, y, z
    (mm) of each sensor (``"tip"`` first; another sensor's names carry it as a suffix)."""
    return Channels(
        commands=(Channel("A", "mm"), Channel("B", "mm")),
        tendons=TENDON_NAMES,
        outputs=tuple(
            Channel(axis if sensor == "tip" else f"{axis}_{sensor}", "mm", sensor)
            for sensor in sensors
            for axis in "xyz"
        ),
    )
