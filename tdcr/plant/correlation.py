"""Delay of the plant (thesis fig. 3.8): normalised cross-correlations of the tendon commands
with the tip axes and the autocorrelation of each axis, from a run of the twin or from any
recording (:mod:`tdcr.sysid.analysis` uses :func:`correlations` on identification runs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.plant.safety import SafetyConfig, safe_twin
from tdcr.plant.signals import random_square_wave


@dataclass
class CrossCorrelation:
    """Normalised cross-correlation of each tendon command with each tip axis (thesis fig. 3.8)."""

    lags: np.ndarray
    correlation: np.ndarray
    """Shape (2 commands, 3 axes, lags): corr(u_i[k], x_j[k + lag])."""
    autocorrelation: np.ndarray
    """Shape (3 axes, lags): corr(x_j[k], x_j[k + lag])."""

    def peak_lag(self, command: int, axis: int) -> int:
        """Lag (samples) of the largest |correlation| between a command and an axis."""
        return int(self.lags[np.argmax(np.abs(self.correlation[command, axis]))])

    def metrics(self) -> dict:
        return {
            "peak_lag_A_to_x_samples": self.peak_lag(0, 0),
            "peak_lag_B_to_y_samples": self.peak_lag(1, 1),
            "peak_correlation_A_to_x": float(np.max(np.abs(self.correlation[0, 0]))),
            "thesis_peak_lag_samples": 11,
        }


def normalised_correlation(a: np.ndarray, b: np.ndarray, max_lag: int) -> np.ndarray:
    """corr(a[k], b[k + lag]) for lag = 0..max_lag, normalised by the standard deviations."""
    a = (a - a.mean()) / (a.std() or 1.0)
    b = (b - b.mean()) / (b.std() or 1.0)
    n = len(a)
    return np.array([np.dot(a[: n - lag], b[lag:]) / (n - lag) for lag in range(max_lag + 1)])


def cross_correlation(
    config: TwinConfig,
    n_samples: int = 2400,
    max_lag: int = 40,
    seed: int = 1,
    safety: SafetyConfig | None = None,
) -> CrossCorrelation:
    """Drive the thesis's random square wave and correlate commands with the tracked tip."""
    plant = safe_twin(config, safety)
    plant.reset()
    commands = random_square_wave(np.random.default_rng(seed), n_samples, amplitude_mm=config.tendon_limit_mm)
    positions = np.empty((n_samples, 3))
    for k, command in enumerate(commands):
        plant.step(command)
        positions[k] = plant.plant.tip_position_mm()
    return correlations(commands, positions, max_lag)


def correlations(commands_mm: np.ndarray, positions_mm: np.ndarray, max_lag: int) -> CrossCorrelation:
    """Cross-correlations of commands A, B with each axis and autocorrelations of each axis."""
    correlation = np.array(
        [
            [normalised_correlation(commands_mm[:, i], positions_mm[:, j], max_lag) for j in range(3)]
            for i in range(2)
        ]
    )
    autocorrelation = np.array(
        [normalised_correlation(positions_mm[:, j], positions_mm[:, j], max_lag) for j in range(3)]
    )
    return CrossCorrelation(np.arange(max_lag + 1), correlation, autocorrelation)
