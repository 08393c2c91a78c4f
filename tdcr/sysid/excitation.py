"""Excitation signals for identification runs: square waves (thesis) and multisines.

The thesis excited the robot with independent random-amplitude square waves and found its
model too damped; it names a broader excitation (frequency sweep / multisine) as the fix.
Both are here, seeded, as one command per motor (the plant's ``channels.n_commands``) in mm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from tdcr.errors import TdcrError
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.signals import random_square_wave

ExcitationKind = Literal["square", "multisine", "step"]


@dataclass(frozen=True)
class ExcitationConfig:
    """What to drive the plant with during an identification run."""

    kind: ExcitationKind = "square"
    """``square``: thesis §3.3.1; ``multisine``: random-phase sum of tones over ``band_hz``;
    ``step``: the first motor (pair A/D) steps from 0 to ``amplitude_mm`` after ``step_time_s``
    (thesis fig. 4.4)."""
    amplitude_mm: float = 8.0
    """Largest command per tendon pair (mm)."""
    hold_samples: int = 10
    """Square wave: samples each random amplitude is held (10 at 40 Hz excites up to ~5 Hz)."""
    band_hz: tuple[float, float] = (0.05, 6.0)
    """Multisine: lowest and highest tone (Hz); the twin's first mode is near 2.5–3 Hz."""
    n_tones: int = 60
    """Multisine: number of tones, spaced log-uniformly over the band."""
    step_time_s: float = 1.0
    """Step: time of the step (s)."""
    seed: int = 0
    """Seed of the amplitudes / phases (same seed, same signal)."""

    def __post_init__(self) -> None:
        if self.kind not in ("square", "multisine", "step"):
            raise TdcrError(f"excitation kind must be 'square', 'multisine' or 'step'. Got {self.kind!r}")
        if self.amplitude_mm <= 0 or self.hold_samples < 1 or self.n_tones < 1:
            raise TdcrError("amplitude_mm must be > 0, hold_samples and n_tones >= 1")
        low, high = self.band_hz
        if not 0 < low < high:
            raise TdcrError(f"band_hz must satisfy 0 < low < high. Got {self.band_hz}")

    def to_dict(self) -> dict:
        return {**asdict(self), "band_hz": list(self.band_hz)}


def multisine(
    rng: np.random.Generator,
    n_samples: int,
    rate_hz: float,
    band_hz: tuple[float, float],
    n_tones: int,
    amplitude_mm: float,
    n_commands: int,
) -> np.ndarray:
    """Independent multisines, one per motor, scaled so each peaks at ``amplitude_mm``.

    Tones are log-spaced over the band (more of them where the robot's dynamics change
    fastest, at low frequency) with equal amplitude and uniform random phases.
    """
    if band_hz[1] >= rate_hz / 2:
        raise TdcrError(f"band_hz upper edge {band_hz[1]} Hz must be below Nyquist ({rate_hz / 2} Hz)")
    t = np.arange(n_samples) / rate_hz
    frequencies = np.geomspace(band_hz[0], band_hz[1], n_tones)
    signals = []
    for _ in range(n_commands):
        phases = rng.uniform(0, 2 * np.pi, n_tones)
        signal = np.sin(2 * np.pi * frequencies[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
        signals.append(amplitude_mm * signal / np.abs(signal).max())
    return np.stack(signals, axis=1)


def excitation_commands(
    config: ExcitationConfig, n_samples: int, rate_hz: float = TRACKER_RATE_HZ, *, n_commands: int
) -> np.ndarray:
    """The (n_samples, n_commands) command sequence in mm for ``config``, independent per motor
    (a step moves the first motor only)."""
    rng = np.random.default_rng(config.seed)
    if config.kind == "square":
        return random_square_wave(rng, n_samples, config.hold_samples, config.amplitude_mm, width=n_commands)
    if config.kind == "step":
        commands = np.zeros((n_samples, n_commands))
        commands[round(config.step_time_s * rate_hz) :, 0] = config.amplitude_mm
        return commands
    return multisine(rng, n_samples, rate_hz, config.band_hz, config.n_tones, config.amplitude_mm, n_commands)
