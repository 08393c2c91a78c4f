"""Changes of the twin scheduled on its clock: the robot changing after it was identified.

A :class:`TwinEvent` in :attr:`tdcr.plant.config.TwinConfig.events` happens at the first
control step at or after ``at_s`` of the twin's clock (which starts at 0 when the twin is built
or restored and runs through resets and holds), and stays: a later reset does not undo it
(restoring the initial state does). The kinds are what happens to a bench between two
identifications:

* ``tip_payload``: ``value`` kg fixed at the tip (an instrument, a camera);
* ``tendon_stiffness``: ``tendon``'s series stiffness multiplied by ``value`` (a tendon that
  stretches, a loop retuned);
* ``tendon_slack``: ``value`` mm of slack in ``tendon``: it must be pulled that much further
  before it pulls. A tension reset takes the slack up, as it does on the bench;
* ``bent_hold``: the twin holds ``command_mm`` for ``value`` s (an hour bent: creep), its
  clock jumping by the hold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from tdcr.errors import TdcrError, is_number, refuse_unknown_keys

EVENT_KINDS = ("tip_payload", "tendon_stiffness", "tendon_slack", "bent_hold")
"""What can happen to the twin (the module docstring says what each does)."""
TENDON_EVENTS = ("tendon_stiffness", "tendon_slack")


@dataclass(frozen=True)
class TwinEvent:
    """One scheduled change of the twin."""

    at_s: float
    """When, on the twin's clock (s): the first control step at or after it."""
    kind: str
    """One of :data:`EVENT_KINDS`."""
    value: float
    """``tip_payload``: kg added; ``tendon_stiffness``: factor (> 0); ``tendon_slack``: mm
    (≥ 0); ``bent_hold``: seconds held."""
    tendon: str = ""
    """The tendon of a tendon event, by the twin's tendon names (``A``…``D``; two sections:
    ``A1``…``D2``)."""
    command_mm: tuple[float, ...] = ()
    """The command a ``bent_hold`` holds (mm per motor)."""

    def check(self, error: type[TdcrError] = TdcrError) -> None:
        """Refuse an event that cannot happen, naming the field."""
        if self.kind not in EVENT_KINDS:
            raise error(f"an event's kind is one of {list(EVENT_KINDS)}. Got {self.kind!r}")
        for name in ("at_s", "value"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise error(f"{self.kind} event: {name} must be a finite number >= 0. Got {value!r}")
        if self.kind == "tendon_stiffness" and self.value <= 0:
            raise error(f"tendon_stiffness event: value is a factor > 0. Got {self.value!r}")
        if (self.kind in TENDON_EVENTS) != bool(self.tendon):
            raise error(f"{self.kind} event: 'tendon' names the tendon of a tendon event, and only of one")
        if (self.kind == "bent_hold") != bool(self.command_mm):
            raise error(
                f"{self.kind} event: 'command_mm' is the held command of a bent_hold, and only of one"
            )
        if not all(is_number(v) and math.isfinite(v) for v in self.command_mm):
            raise error(f"bent_hold event: command_mm must be finite numbers. Got {self.command_mm!r}")

    def to_dict(self) -> dict[str, Any]:
        return {field.name: getattr(self, field.name) for field in fields(self)} | {
            "command_mm": list(self.command_mm)
        }


def events_from(data: Any, source: str, error: type[TdcrError] = TdcrError) -> tuple[TwinEvent, ...]:
    """The events of a config file: a list of objects of :class:`TwinEvent` fields, each checked."""
    if not isinstance(data, list | tuple):
        raise error(f"{source}: events must be a list of event objects. Got {data!r}")
    events = []
    for index, item in enumerate(data):
        if isinstance(item, TwinEvent):
            event = item
        elif isinstance(item, Mapping):
            where = f"{source}: events[{index}]"
            refuse_unknown_keys(item, (f.name for f in fields(TwinEvent)), f"{where}: unknown key(s)", error)
            values = dict(item)
            if isinstance(values.get("command_mm"), list):
                values["command_mm"] = tuple(values["command_mm"])
            try:
                event = TwinEvent(**values)
            except TypeError as problem:
                raise error(f"{where}: {problem}") from None
        else:
            raise error(f"{source}: events[{index}] must be an object of event fields. Got {item!r}")
        event.check(error)
        events.append(event)
    return tuple(events)
