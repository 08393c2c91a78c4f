"""A safety layer between any policy and any :class:`Plant`.

:class:`SafePlant` wraps a plant and guarantees, whatever it is asked to send:

* nothing non-finite or mis-shaped is sent: the last safe command is held instead;
* commands stay within ±``tendon_limit_mm`` (clipped);
* each pair's command changes by at most ``max_step_mm`` per tracker period (rate limit);
* it fails closed: a tension above ``tension_limit_n`` or below ``min_tension_n``, a
  non-finite tension or displacement, or a position the plant gave as valid but non-finite
  triggers a safe stop (a tension-controlled reset), and so do ``watchdog_steps`` invalid
  readings in a row;
* the reading of every reset (the caller's and a safe stop's) is checked the same way: an
  unsafe one is counted and the reset tried once more; a plant whose reset reading is unsafe
  twice in a row raises :class:`~tdcr.plant.interface.SensorFaultError`;
* a reading that cannot be interpreted (a tension array of the wrong length, values that are
  not numbers) stops the plant and raises :class:`~tdcr.plant.interface.SensorFaultError`.

Every intervention is counted in :attr:`SafePlant.interventions`; the ones of the last
step are in :attr:`SafePlant.last_interventions`, and a safe stop of the last step (with
the reading that caused it) in :attr:`SafePlant.last_stop`.

Every path that commands a plant builds it with :func:`safe_plant` or :func:`safe_twin`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.plant.interface import Plant, PlantError, PlantLimits, Reading, SensorFaultError, check_reading
from tdcr.plant.twin import MujocoTwin

SAFE_STOPS = ("tension_stop", "non_finite_stop", "watchdog_stop", "sensor_fault_stop")
"""Interventions that reset the plant."""

RESET_ATTEMPTS = 2
"""Resets tried in a row before an unsafe reset reading is a :class:`SensorFaultError`: a
second tension-controlled reset clears a transient fault; one that persists is the plant's."""


class SafeStopError(PlantError):
    """The safety layer stopped the plant where the caller cannot go on (a recording, a
    sweep, an open-loop replay): its data after the reset would not follow from its commands."""


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the safety layer enforces."""

    max_step_mm: float = 16.0
    """Largest change of a pair's command per tracker period (mm). 16 mm is the whole
    ±8 mm range, i.e. the layer does not rate-limit by default, because the commands the
    pipeline is built on need it (``benchmarks/rate_limit_need.py``, RESULTS.md): the
    thesis's identification excitation is a square wave that the bench followed, with steps
    up to 15.8 mm per period (10.9 mm at the 99th percentile), and the model-based experts
    step by up to 11.3 mm. A tighter default would change the identification data, cut the
    experts' bang-bang inputs and turn SAC's action into a rate-limited one (another
    learning problem than the thesis's). What protects the robot by default is the
    clipping, the tension stop and the watchdog; a bench whose motors must not be stepped
    sets this to its motor's speed limit × 25 ms (docs/safety.md)."""
    tension_limit_n: float | None = None
    """Tension that triggers a safe stop (N); None: the plant's own limit."""
    min_tension_n: float = -1.0
    """Tension below which a reading is a fault that triggers a safe stop (N). A tendon can
    only pull, so a tension well below zero is a broken or drifting load cell; the 1 N margin
    below zero leaves room for a load cell's zero offset and noise (the twin's noise is
    0.01 N around a 0.15 N pretension)."""
    watchdog_steps: int = 20
    """Consecutive invalid readings that trigger a safe stop."""

    def __post_init__(self) -> None:
        if not self.max_step_mm > 0 or self.watchdog_steps < 1:
            raise ValueError("max_step_mm must be > 0 and watchdog_steps >= 1")
        if self.tension_limit_n is not None and not self.tension_limit_n > 0:
            raise ValueError(f"tension_limit_n must be > 0 or None. Got {self.tension_limit_n}")
        if not (math.isfinite(self.min_tension_n) and self.min_tension_n <= 0):
            raise ValueError(f"min_tension_n must be a finite number <= 0. Got {self.min_tension_n}")

    def to_dict(self) -> dict:
        """JSON-ready form (for a run's metadata)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SafeStop:
    """A safe stop of the last step: why, and the reading that caused it (before the reset)."""

    reason: str
    reading: Reading | None
    """None when the reading itself was a fault (:class:`SensorFaultError`)."""


class SafePlant(Plant):
    """A plant seen through the safety layer; same protocol, safe by construction.

    ``plant`` is the wrapped plant (for analyses that read a simulator's ground truth; never
    command it directly).
    """

    def __init__(self, plant: Plant, config: SafetyConfig | None = None) -> None:
        if isinstance(plant, SafePlant):
            raise TypeError("plant is already behind the safety layer; use safe_plant() to reuse it")
        self.plant = plant
        self.config = config or SafetyConfig()
        limits = plant.limits
        self._limit = limits.tendon_limit_mm
        self._tension_limit = self.config.tension_limit_n or limits.tension_limit_n
        self.simulated_hold = plant.simulated_hold
        self._channels = limits.channels
        self._last = np.zeros(self._channels.n_commands)
        self._invalid_run = 0
        self.interventions: Counter[str] = Counter()
        self.last_interventions: list[str] = []
        self.last_stop: SafeStop | None = None

    @property
    def limits(self) -> PlantLimits:
        return self.plant.limits

    @property
    def clip_count(self) -> int:  # type: ignore[override]
        return self.interventions["clipped"]

    @property
    def restorable(self) -> bool:  # type: ignore[override]
        return self.plant.restorable

    def restore_initial_state(self, seed: int) -> None:
        """The wrapped plant's (the layer's own state starts over at the next :meth:`reset`;
        its intervention counts keep counting)."""
        self.plant.restore_initial_state(seed)

    @property
    def stops(self) -> int:
        """Safe stops so far."""
        return sum(self.interventions[reason] for reason in SAFE_STOPS)

    def refuse_stops_since(self, stops_before: int, what: str) -> None:
        """Raise :class:`SafeStopError` if a safe stop happened since ``stops`` was ``stops_before``."""
        if self.stops > stops_before:
            reasons = {r: self.interventions[r] for r in SAFE_STOPS if self.interventions[r]}
            raise SafeStopError(
                f"{what}: the safety layer stopped the plant ({reasons}), so what follows would not "
                "come from the commands; check the plant (tensions, tracker) and run it again"
            )

    def description(self) -> dict:
        """The safety config in force, with the tension limit it resolved to (for metadata)."""
        return {**self.config.to_dict(), "tension_limit_n": self._tension_limit}

    def reset(self) -> Reading:
        """The plant's reset, its reading checked (interventions of this reset in
        :attr:`last_interventions`)."""
        self.last_interventions = []
        self.last_stop = None
        return self._checked_reset()

    def _checked_reset(self) -> Reading:
        """Reset the plant until its reading is safe, at most :data:`RESET_ATTEMPTS` times."""
        self._last = np.zeros(self._channels.n_commands)
        self._invalid_run = 0
        for _ in range(RESET_ATTEMPTS):
            reading = self._read(self.plant.reset)
            fault = self._fault(reading)
            if fault is None:
                return reading
            self._intervene(fault)
            if self.last_stop is None:  # a safe stop's own reset keeps the reading that caused it
                self.last_stop = SafeStop(fault, reading)
        self._intervene("sensor_fault_stop")
        raise SensorFaultError(
            f"the plant's reset reading was unsafe {RESET_ATTEMPTS} times in a row ({fault}: tensions "
            f"{reading.tendon_tension_n.tolist()} N, displacements {reading.tendon_displacement_mm.tolist()} "
            "mm): check the load cells, the tendons and the tracker before running again"
        )

    def _intervene(self, reason: str) -> None:
        self.interventions[reason] += 1
        self.last_interventions.append(reason)

    def _safe_stop(self, reason: str, reading: Reading | None) -> Reading:
        self._intervene(reason)
        self.last_stop = SafeStop(reason, reading)
        return self._checked_reset()

    def safe_command(self, command: object) -> np.ndarray:
        """The command the layer would send for ``command`` now (records interventions)."""
        try:
            requested = np.asarray(command, dtype=float).reshape(self._channels.n_commands)
        except (TypeError, ValueError):
            requested = None
        if requested is None or not np.all(np.isfinite(requested)):
            self._intervene("non_finite_held")
            return self._last.copy()
        clipped = np.clip(requested, -self._limit, self._limit)
        if np.any(clipped != requested):
            self._intervene("clipped")
        step = self.config.max_step_mm
        limited = np.clip(clipped, self._last - step, self._last + step)
        if np.any(limited != clipped):
            self._intervene("rate_limited")
        return limited

    def _fault(self, reading: Reading) -> str | None:
        """The safe stop ``reading`` calls for (``non_finite_stop``, ``tension_stop``), or None."""
        finite = np.all(np.isfinite(reading.tendon_tension_n)) and np.all(
            np.isfinite(reading.tendon_displacement_mm)
        )
        if not finite or reading.position_rejected:
            return "non_finite_stop"
        tension = reading.tendon_tension_n
        if np.any(tension > self._tension_limit) or np.any(tension < self.config.min_tension_n):
            return "tension_stop"
        return None

    def _checked(self, reading: Reading) -> Reading:
        """``reading``, or a safe stop's reset reading if ``reading`` must not be trusted."""
        fault = self._fault(reading)
        if fault is not None:
            return self._safe_stop(fault, reading)
        self._invalid_run = 0 if reading.valid else self._invalid_run + 1
        if self._invalid_run >= self.config.watchdog_steps:
            return self._safe_stop("watchdog_stop", reading)
        return reading

    def _read(self, read: Callable[..., Reading], *args: object) -> Reading:
        """``read(*args)`` (the plant's step, hold or reset); a reading that cannot be
        interpreted stops the plant, is counted, and raises :class:`SensorFaultError`."""
        try:
            reading = read(*args)
            check_reading(reading, self._channels)
            return reading
        except SensorFaultError as error:
            self._intervene("sensor_fault_stop")
            self.last_stop = SafeStop("sensor_fault_stop", None)
            self._stop_after_fault()
            raise SensorFaultError(f"{error}; the plant was stopped safely (tension reset)") from error

    def _stop_after_fault(self) -> None:
        """A tension reset after a reading that could not be read; its own reading is not
        trusted either (the same sensor gave it), only whether the reset raised."""
        self._last = np.zeros(self._channels.n_commands)
        self._invalid_run = 0
        with contextlib.suppress(SensorFaultError):
            self.plant.reset()

    def _send(self, send: Callable[..., Reading], sent: np.ndarray, *args: float) -> Reading:
        """``send(sent, *args)`` (the plant's step or hold); check what comes back."""
        self._last = sent
        return self._checked(self._read(send, sent, *args))

    def _begin_step(self, command: object) -> np.ndarray:
        self.last_interventions = []
        self.last_stop = None
        return self.safe_command(command)

    def step(self, command: object) -> Reading:
        return self._send(self.plant.step, self._begin_step(command))

    def hold(self, command: object, duration_s: float) -> Reading:
        """Hold ``command`` through the layer. A real-time plant is stepped period by period
        (every reading checked). A simulator's fast hold (``simulated_hold``) is stepped only
        while the rate limit still ramps towards the command; the held command then goes to
        the simulator's hold, and its last reading is checked."""
        if not self.simulated_hold:
            return super().hold(command, duration_s)
        period = 1.0 / self.limits.rate_hz
        remaining = duration_s
        while True:
            sent = self._begin_step(command)
            if "rate_limited" not in self.last_interventions or remaining <= period + 1e-9:
                return self._send(self.plant.hold, sent, remaining)
            reading = self._send(self.plant.step, sent)
            remaining -= period
            if self.last_stop is not None:
                return reading


def safe_plant(plant: Plant, config: SafetyConfig | None = None) -> SafePlant:
    """``plant`` behind the safety layer: the one factory every commanding path uses.

    A plant already behind the layer is returned as it is (refused if ``config`` asks for
    other limits than it has).
    """
    if isinstance(plant, SafePlant):
        if config is not None and config != plant.config:
            raise ValueError(f"plant is already behind the safety layer with {plant.config}, not {config}")
        return plant
    return SafePlant(plant, config)


def safe_twin(
    config: TwinConfig | None = None, safety: SafetyConfig | None = None, strict: bool = False
) -> SafePlant:
    """A fresh :class:`MujocoTwin` of ``config`` behind the safety layer."""
    return SafePlant(MujocoTwin(config, strict=strict), safety)
