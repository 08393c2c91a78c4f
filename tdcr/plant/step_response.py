"""The step response of the tip (thesis fig. 4.4): overshoot, ringing frequency and damping,
settling time; of the twin here, of a model against the plant in :mod:`tdcr.sysid.validate`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.plant.safety import SafetyConfig, safe_twin


def motor_command(width: int, motor: int, value_mm: float) -> np.ndarray:
    """A command of ``width`` motors: ``value_mm`` on ``motor``, 0 on the others."""
    command = np.zeros(width)
    command[motor] = value_mm
    return command


@dataclass
class StepResponse:
    """Tip x after a step of tendon pair A/D, motor 0 (thesis fig. 4.4; ``A1`` on a twin of
    several sections, whose proximal A tendon pulls toward +x at the default 0°)."""

    times_s: np.ndarray
    positions_mm: np.ndarray
    step_mm: float
    step_time_s: float

    def metrics(self) -> dict:
        x = self.positions_mm[:, 0]
        before = x[self.times_s < self.step_time_s]
        after = x[self.times_s >= self.step_time_s]
        initial, final = before[-10:].mean(), after[-20:].mean()
        change = final - initial
        deviation = (after - final) * np.sign(change)
        peaks = _local_maxima(deviation)
        overshoot = float(deviation[peaks[0]] / abs(change)) if peaks.size else 0.0
        band = np.abs(deviation) > 0.05 * abs(change)
        period_s = float(self.times_s[1] - self.times_s[0])
        return {
            "step_mm": self.step_mm,
            "overshoot_percent": 100 * overshoot,
            "peak_time_s": float((peaks[0] + 1) * period_s) if peaks.size else None,
            **_ringing(deviation, peaks, period_s),
            "settling_time_5pct_s": float(np.nonzero(band)[0].max() + 1) * period_s if band.any() else 0.0,
        }


def _local_maxima(signal: np.ndarray) -> np.ndarray:
    """Indices of strict local maxima that lie above zero."""
    inner = (signal[1:-1] > signal[:-2]) & (signal[1:-1] >= signal[2:]) & (signal[1:-1] > 0)
    return np.nonzero(inner)[0] + 1


def _ringing(deviation: np.ndarray, peaks: np.ndarray, sample_period_s: float) -> dict:
    """Frequency and damping ratio of the ringing from the first two overshoot peaks.

    Logarithmic decrement δ = ln(p1/p2) gives ζ = δ / sqrt(4π² + δ²).
    """
    if peaks.size < 2:
        return {"oscillation_hz": None, "damping_ratio": None}
    period_s = (peaks[1] - peaks[0]) * sample_period_s
    decrement = float(np.log(deviation[peaks[0]] / deviation[peaks[1]]))
    return {
        "oscillation_hz": 1.0 / period_s,
        "damping_ratio": decrement / float(np.sqrt(4 * np.pi**2 + decrement**2)),
    }


def step_response(
    config: TwinConfig, step_mm: float = 4.0, duration_s: float = 4.0, safety: SafetyConfig | None = None
) -> StepResponse:
    """Hold 0 for 1 s, then step pair A/D (motor 0; the others stay at 0) to ``step_mm``;
    record the true tip."""
    plant = safe_twin(config, safety)
    plant.reset()
    width = plant.limits.channels.n_commands
    rate = config.control_rate_hz
    times, positions = [], []
    for k in range(round((1.0 + duration_s) * rate)):
        t = k / rate
        plant.step(motor_command(width, 0, step_mm if t >= 1.0 else 0.0))
        times.append(t)
        positions.append(plant.plant.tip_position_mm())
    return StepResponse(np.array(times), np.array(positions), step_mm, 1.0)
