"""The plant protocol: what any tendon-driven robot, twin or bench, offers the pipeline.

The protocol is synchronous at the tracker's rate: :meth:`Plant.step` sends one command
and returns the next tracker reading one period later. A real bench implements it with a
ROS or serial bridge; :class:`tdcr.plant.twin.MujocoTwin` implements it in MuJoCo. The plant
knows nothing of goals or rewards (those live in the environment's task).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np

from tdcr.plant.channels import TENDON_NAMES, Channel, Channels, endoscope_channels

__all__ = ["TENDON_NAMES", "Channel", "Channels", "endoscope_channels"]  # the protocol's vocabulary


class PlantError(RuntimeError):
    """Base class of faults raised by a plant."""


class PlantDivergenceError(PlantError):
    """The simulation became unstable (MuJoCo raised a bad-qacc/qvel/qpos warning)."""


class PlantNotReadyError(PlantError):
    """The plant was stepped before its first :meth:`Plant.reset`, or after a fault."""


class SensorFaultError(PlantError):
    """A reading that cannot be interpreted (e.g. a tension array of the wrong length)."""


class InvalidCommandError(ValueError):
    """A command is not one finite number per motor, or is out of range in strict mode."""


def _float_array(value: object, name: str) -> np.ndarray:
    """``value`` as a float array (a plant may hand lists or integer arrays); a value that is
    not numbers is a :class:`SensorFaultError` naming the field."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise SensorFaultError(
            f"reading's {name} is not numbers ({error}): check the plant's sensor driver"
        ) from None


@dataclass(frozen=True)
class Reading:
    """One tracker sample and the actuator measurements taken with it.

    ``position_mm`` is ``None`` when the tracker reported an invalid sample: an invalid
    position is never a zero or NaN that could pass as a number. A non-finite position
    given by a plant is turned into ``None`` here (and ``position_rejected`` set), so it can
    never reach an observation, a reward or an error. Every array is stored as a float array
    (a plant may give lists). Arrays that are not 1-D, or values that are not numbers, raise
    :class:`SensorFaultError`; :func:`check_reading` checks their widths against a
    plant's channels.
    """

    time_s: float
    """Plant clock when the sample was taken (s since the plant was created)."""
    position_mm: np.ndarray | None
    """Tracked coordinates (the plant's :attr:`Channels.outputs`: tip x, y, z first) in the
    plant frame (mm), or ``None`` if invalid."""
    tendon_displacement_mm: np.ndarray
    """Measured (encoder) displacement of each tendon (:attr:`Channels.tendons`; mm, + = pulled)."""
    tendon_tension_n: np.ndarray
    """Measured tension of each tendon (N)."""
    command_mm: np.ndarray
    """Displacement command of each motor actually sent (after clipping) (mm)."""
    clipped: bool = False
    """True when the requested command exceeded the tendon limit and was clipped."""
    position_rejected: bool = False
    """True when the plant gave a non-finite position, which was replaced by ``None``."""

    def __post_init__(self) -> None:
        arrays = ["tendon_tension_n", "tendon_displacement_mm", "command_mm"]
        for name in arrays if self.position_mm is None else [*arrays, "position_mm"]:
            object.__setattr__(self, name, _float_array(getattr(self, name), name))
        try:
            object.__setattr__(self, "time_s", float(self.time_s))
        except (TypeError, ValueError) as error:
            raise SensorFaultError(
                f"reading's time_s is not a number ({error}): check the plant's clock"
            ) from None
        for name in ("tendon_tension_n", "tendon_displacement_mm", "command_mm"):
            if np.ndim(getattr(self, name)) != 1:
                raise SensorFaultError(
                    f"reading's {name} has shape {np.shape(getattr(self, name))}, expected one value "
                    "per tendon (or motor): check the plant's sensor driver"
                )
        if self.position_mm is None:
            return
        if np.ndim(self.position_mm) != 1:
            raise SensorFaultError(
                f"reading's position_mm has shape {np.shape(self.position_mm)}, expected one value "
                "per tracked coordinate"
            )
        if not np.all(np.isfinite(self.position_mm)):
            object.__setattr__(self, "position_mm", None)
            object.__setattr__(self, "position_rejected", True)

    @property
    def valid(self) -> bool:
        """Whether the tracker returned a (finite) position for this sample."""
        return self.position_mm is not None


@dataclass(frozen=True)
class PlantLimits:
    """Limits and metadata of a plant, as data."""

    rate_hz: float
    """Tracker (and control) rate (Hz)."""
    tendon_limit_mm: float
    """Largest absolute displacement command per tendon pair (mm)."""
    tension_limit_n: float
    """Largest safe tendon tension (N)."""
    workspace_mm: dict[str, tuple[float, float]]
    """Range of each tracked coordinate reached at ±limit, in the channels' output order:
    {"x": (min, max), ...} (mm)."""
    channels: Channels
    """The plant's commands, tendons and tracked outputs (every width comes from here)."""

    @property
    def period_s(self) -> float:
        """Time between readings (s)."""
        return 1.0 / self.rate_hz

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "rate_hz": self.rate_hz,
            "tendon_limit_mm": self.tendon_limit_mm,
            "tension_limit_n": self.tension_limit_n,
            "workspace_mm": {axis: list(bounds) for axis, bounds in self.workspace_mm.items()},
            "channels": self.channels.to_dict(),
        }


def check_reading(reading: Reading, channels: Channels) -> None:
    """A :class:`SensorFaultError` if ``reading``'s arrays do not have ``channels``' widths."""
    widths = {
        "tendon_tension_n": channels.n_tendons,
        "tendon_displacement_mm": channels.n_tendons,
        "command_mm": channels.n_commands,
    }
    if reading.position_mm is not None:
        widths["position_mm"] = channels.n_outputs
    for name, width in widths.items():
        shape = np.shape(getattr(reading, name))
        if shape != (width,):
            raise SensorFaultError(
                f"reading's {name} has shape {shape}, expected ({width},) for this plant's "
                "channels: check the plant's sensor driver"
            )


def check_command(
    command: object, limit_mm: float, strict: bool, channels: Channels
) -> tuple[np.ndarray, bool]:
    """Validate a displacement command (one per motor of ``channels``) and clip it to
    ±``limit_mm``.

    Returns the command to send and whether it was clipped. Non-finite or wrongly shaped
    commands are refused; in ``strict`` mode out-of-range commands are refused too.
    """
    names = ", ".join(channels.command_names)
    try:
        array = np.asarray(command, dtype=float)
    except (TypeError, ValueError) as error:
        raise InvalidCommandError(
            f"command must be {channels.n_commands} numbers (mm for {names}): {error}"
        ) from error
    if array.shape != (channels.n_commands,):
        raise InvalidCommandError(
            f"command must have shape ({channels.n_commands},) (motors {names} in mm). "
            f"Got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise InvalidCommandError(f"command must be finite. Got {array.tolist()}; nothing was sent")
    clipped = bool(np.any(np.abs(array) > limit_mm))
    if clipped and strict:
        raise InvalidCommandError(
            f"command {array.tolist()} mm exceeds the tendon limit ±{limit_mm} mm (strict mode)"
        )
    return np.clip(array, -limit_mm, limit_mm), clipped


class Plant(abc.ABC):
    """A tendon-driven continuum robot, each motor driving an antagonistic tendon pair; its
    :attr:`limits` ``.channels`` say how many motors, tendons and tracked coordinates it has.

    Implementations must: clip commands to ±``limits.tendon_limit_mm`` and count clips
    (or refuse them in strict mode); refuse non-finite commands; mark invalid tracker
    samples with ``position_mm=None``.
    """

    clip_count: int = 0
    """Commands clipped since the plant was created."""
    simulated_hold: bool = False
    """True when :meth:`hold` is a simulator's fast path (not real-time stepping); the safety
    layer then hands a held, already safe command to it and checks its last reading."""
    restorable: bool = False
    """True when :meth:`restore_initial_state` can return the plant to the state it was built
    in (a simulator). A real bench cannot: its hysteresis and creep are physical."""

    @property
    @abc.abstractmethod
    def limits(self) -> PlantLimits:
        """Limits and metadata of this plant."""

    @abc.abstractmethod
    def reset(self) -> Reading:
        """Tension-controlled reset to neutral (equal tendon tension); returns the first reading.

        The rest position after a reset depends on the history (hysteresis, creep).
        """

    @abc.abstractmethod
    def step(self, command: object) -> Reading:
        """Send one displacement per motor (mm; each pulls one tendon of its pair and releases
        the other by as much), return the next reading."""

    def hold(self, command: object, duration_s: float) -> Reading:
        """Keep sending ``command`` for ``duration_s`` seconds; return the last reading.

        The default steps in real time; a simulator may override it with a faster path.
        """
        steps = max(1, math.ceil(duration_s * self.limits.rate_hz - 1e-9))
        reading = self.step(command)
        for _ in range(steps - 1):
            reading = self.step(command)
        return reading

    def restore_initial_state(self, seed: int) -> None:
        """Return to the state the plant was built in, its random generators re-derived from
        ``seed``; :meth:`reset` comes next, as on a new plant. Only where :attr:`restorable`:
        by default a :class:`PlantError` (a real plant cannot forget its history)."""
        raise PlantError(
            f"{type(self).__name__} cannot return to its initial state (restorable is False): "
            "its hysteresis and creep are physical; reset() it instead"
        )

    def close(self) -> None:  # noqa: B027  (optional hook: most plants hold nothing to release)
        """Release hardware or simulator resources (no-op by default)."""
