"""A safety layer between any policy and any :class:`Plant` (issue 8, first part).

:class:`SafePlant` wraps a plant and guarantees, whatever it is asked to send:

* nothing non-finite or mis-shaped is sent: the last safe command is held instead;
* commands stay within ±``tendon_limit_mm`` (clipped);
* each pair's command changes by at most ``max_step_mm`` per tracker period (rate limit);
* a tension above ``tension_limit_n`` triggers a safe stop: a tension-controlled reset;
* ``watchdog_steps`` invalid readings in a row trigger a safe stop too.

Every intervention is counted in :attr:`SafePlant.interventions`; the ones of the last
step are in :attr:`SafePlant.last_interventions`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from tdcr.plant.interface import Plant, PlantLimits, Reading


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the safety layer enforces."""

    max_step_mm: float = 2.0
    """Largest change of a pair's command per tracker period (mm)."""
    tension_limit_n: float | None = None
    """Tension that triggers a safe stop (N); None: the plant's own limit."""
    watchdog_steps: int = 20
    """Consecutive invalid readings that trigger a safe stop."""

    def __post_init__(self) -> None:
        if not self.max_step_mm > 0 or self.watchdog_steps < 1:
            raise ValueError("max_step_mm must be > 0 and watchdog_steps >= 1")


class SafePlant(Plant):
    """A plant seen through the safety layer; same protocol, safe by construction."""

    def __init__(self, plant: Plant, config: SafetyConfig | None = None) -> None:
        self.plant = plant
        self.config = config or SafetyConfig()
        limits = plant.limits
        self._limit = limits.tendon_limit_mm
        self._tension_limit = self.config.tension_limit_n or limits.tension_limit_n
        self._last = np.zeros(2)
        self._invalid_run = 0
        self.interventions: Counter[str] = Counter()
        self.last_interventions: list[str] = []

    @property
    def limits(self) -> PlantLimits:
        return self.plant.limits

    @property
    def clip_count(self) -> int:  # type: ignore[override]
        return self.interventions["clipped"]

    def reset(self) -> Reading:
        self._last = np.zeros(2)
        self._invalid_run = 0
        return self.plant.reset()

    def _safe_stop(self, reason: str) -> Reading:
        self.interventions[reason] += 1
        self.last_interventions.append(reason)
        return self.reset()

    def safe_command(self, command: object) -> np.ndarray:
        """The command the layer would send for ``command`` now (records interventions)."""
        try:
            requested = np.asarray(command, dtype=float).reshape(2)
        except (TypeError, ValueError):
            requested = None
        if requested is None or not np.all(np.isfinite(requested)):
            self.interventions["non_finite_held"] += 1
            self.last_interventions.append("non_finite_held")
            return self._last.copy()
        clipped = np.clip(requested, -self._limit, self._limit)
        if np.any(clipped != requested):
            self.interventions["clipped"] += 1
            self.last_interventions.append("clipped")
        step = self.config.max_step_mm
        limited = np.clip(clipped, self._last - step, self._last + step)
        if np.any(limited != clipped):
            self.interventions["rate_limited"] += 1
            self.last_interventions.append("rate_limited")
        return limited

    def step(self, command: object) -> Reading:
        self.last_interventions = []
        sent = self.safe_command(command)
        reading = self.plant.step(sent)
        self._last = sent
        if np.any(reading.tendon_tension_n > self._tension_limit):
            return self._safe_stop("tension_stop")
        self._invalid_run = 0 if reading.valid else self._invalid_run + 1
        if self._invalid_run >= self.config.watchdog_steps:
            return self._safe_stop("watchdog_stop")
        return reading
