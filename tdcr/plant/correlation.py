"""Delay of the plant (thesis fig. 3.8): normalised cross-correlations of each command with
each tracked output and the autocorrelation of each output, from a run of the twin or from
any recording (:mod:`tdcr.sysid.analysis` uses :func:`correlations` on identification runs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig
from tdcr.plant.safety import SafePlant, SafetyConfig, safe_twin
from tdcr.plant.signals import random_square_wave


@dataclass
class CrossCorrelation:
    """Normalised cross-correlation of each command with each output (thesis fig. 3.8)."""

    lags: np.ndarray
    correlation: np.ndarray
    """Shape (n commands, n outputs, lags): corr(u_i[k], y_j[k + lag])."""
    autocorrelation: np.ndarray
    """Shape (n outputs, lags): corr(y_j[k], y_j[k + lag])."""
    command_names: tuple[str, ...]
    output_names: tuple[str, ...]
    goal_width: int
    """The leading outputs that are the steered point's (the tip's; the plant's lag is read there)."""

    def peak_lag(self, command: int, output: int) -> int:
        """Lag (samples) of the largest |correlation| between a command and an output."""
        return int(self.lags[np.argmax(np.abs(self.correlation[command, output]))])

    def peak_lags(self) -> dict[str, int]:
        """Every command→output pair's peak lag, keyed ``"{command}_to_{output}"``."""
        return {
            f"{c}_to_{o}": self.peak_lag(i, j)
            for i, c in enumerate(self.command_names)
            for j, o in enumerate(self.output_names)
        }

    def main_output(self, command: int = 0) -> int:
        """The tip output a command correlates with most (at any lag): for the endoscope A → x."""
        return int(np.argmax(np.abs(self.correlation[command, : self.goal_width]).max(axis=1)))

    def plant_lag(self) -> int:
        """The plant's lag (samples): the first command's peak lag to its main output (the
        thesis's A→x, 11 samples)."""
        return self.peak_lag(0, self.main_output(0))

    def plant_lag_pair(self) -> str:
        """The pair :meth:`plant_lag` is read on, ``"{command}_to_{output}"`` (``A_to_x``)."""
        return f"{self.command_names[0]}_to_{self.output_names[self.main_output(0)]}"

    def metrics(self) -> dict:
        return {
            "peak_lag_samples": self.peak_lags(),
            "plant_lag_samples": self.plant_lag(),
            "plant_lag_pair": self.plant_lag_pair(),
            "peak_correlation": float(np.max(np.abs(self.correlation[0, self.main_output(0)]))),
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
    """Drive the thesis's random square wave (one column per motor) and correlate each motor's
    command with the true tip x, y, z."""
    plant = safe_twin(config, safety)
    plant.reset()
    channels = plant.limits.channels
    rng = np.random.default_rng(seed)
    commands = random_square_wave(
        rng, n_samples, amplitude_mm=config.tendon_limit_mm, width=channels.n_commands
    )
    positions = np.array([_tip_after(plant, command) for command in commands])
    tip = tuple(c.name for c in channels.outputs[: channels.goal_width])
    return correlations(commands, positions, max_lag, channels.command_names, tip)


def _tip_after(plant: SafePlant, command: np.ndarray) -> np.ndarray:
    plant.step(command)
    return plant.plant.tip_position_mm()


def correlations(
    commands: np.ndarray,
    outputs: np.ndarray,
    max_lag: int,
    command_names: tuple[str, ...],
    output_names: tuple[str, ...],
    goal_width: int | None = None,
) -> CrossCorrelation:
    """Cross-correlations of each command with each output, autocorrelations of each output;
    ``goal_width``: the leading outputs that are the tip's (None: all of them)."""
    correlation = np.array(
        [
            [normalised_correlation(commands[:, i], outputs[:, j], max_lag) for j in range(outputs.shape[1])]
            for i in range(commands.shape[1])
        ]
    )
    autocorrelation = np.array(
        [normalised_correlation(outputs[:, j], outputs[:, j], max_lag) for j in range(outputs.shape[1])]
    )
    steered = outputs.shape[1] if goal_width is None else goal_width
    lags = np.arange(max_lag + 1)
    return CrossCorrelation(lags, correlation, autocorrelation, command_names, output_names, steered)
