"""Tracker dropouts (thesis §3.3.2): how often readings are invalid against the tip's
acceleration and its distance from the rest axis, under the thesis's random square wave."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.plant.safety import SafetyConfig, safe_twin
from tdcr.plant.signals import random_square_wave


@dataclass
class DropoutStatistics:
    """Invalid-reading rate against tip acceleration under the thesis's excitation."""

    accelerations_m_s2: np.ndarray
    lateral_mm: np.ndarray
    """Distance of the true tip from the rest axis at each sample (mm)."""
    invalid: np.ndarray
    bin_edges_m_s2: np.ndarray

    def rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Invalid fraction and sample count per acceleration bin."""
        index = np.digitize(self.accelerations_m_s2, self.bin_edges_m_s2[1:-1])
        counts = np.bincount(index, minlength=len(self.bin_edges_m_s2) - 1)
        invalid = np.bincount(index, weights=self.invalid, minlength=len(counts))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(counts > 0, invalid / np.maximum(counts, 1), np.nan), counts

    def metrics(self) -> dict:
        rates, counts = self.rates()
        low, high = _split_means(self.invalid, self.accelerations_m_s2)
        inner, outer = _split_means(self.invalid, self.lateral_mm)
        return {
            "invalid_fraction": float(self.invalid.mean()),
            "invalid_fraction_low_accel_half": low,
            "invalid_fraction_high_accel_half": high,
            "invalid_fraction_inner_half": inner,
            "invalid_fraction_outer_half": outer,
            "bin_edges_m_s2": self.bin_edges_m_s2.tolist(),
            "invalid_fraction_per_bin": [None if np.isnan(r) else float(r) for r in rates],
            "samples_per_bin": counts.tolist(),
        }


def _split_means(values: np.ndarray, key: np.ndarray) -> tuple[float, float]:
    """Mean of ``values`` where ``key`` is at most its median, and where it is above."""
    median = np.median(key)
    return float(values[key <= median].mean()), float(values[key > median].mean())


def dropout_statistics(
    config: TwinConfig, n_samples: int = 4800, seed: int = 2, safety: SafetyConfig | None = None
) -> DropoutStatistics:
    """Drive the random square wave (one per motor) and record acceleration and validity of
    each reading; the acceleration and lateral distance are the tip's (what the tracker's
    dropout model reads, for every sensor)."""
    plant = safe_twin(config, safety)
    twin = plant.plant
    plant.reset()
    width = plant.limits.channels.n_commands
    rng = np.random.default_rng(seed)
    commands = random_square_wave(rng, n_samples, amplitude_mm=config.tendon_limit_mm, width=width)
    accelerations, lateral, invalid = np.empty(n_samples), np.empty(n_samples), np.empty(n_samples)
    for k, command in enumerate(commands):
        reading = plant.step(command)
        accelerations[k] = twin.last_acceleration_m_s2
        lateral[k] = np.hypot(*twin.tip_position_mm()[:2])
        invalid[k] = not reading.valid
    edges = np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 1000.0])
    return DropoutStatistics(accelerations, lateral, invalid, edges)
