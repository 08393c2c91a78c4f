"""Correlation analysis of a recording (thesis fig. 3.8): it justifies the NARX delays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tdcr.errors import TdcrError
from tdcr.plant.correlation import CrossCorrelation, correlations
from tdcr.sysid.recording import Recording


def correlation_analysis(recording: Recording, max_lag: int = 40) -> CrossCorrelation:
    """Autocorrelation of each output, cross-correlation of each command with each output.

    Needs every position known (run it on a repaired recording) and finite signals.
    """
    recording.check_signals()
    positions = recording.positions_mm
    if not np.all(np.isfinite(positions)):
        raise TdcrError("the recording has invalid samples; repair it first (`tdcr sysid repair`)")
    if len(recording) <= 2 * max_lag:
        raise TdcrError(
            f"the recording has {len(recording)} samples; need more than {2 * max_lag} for lag {max_lag}"
        )
    channels = recording.channels
    names = channels.command_names, channels.output_names
    return correlations(recording.commands_mm, positions, max_lag, *names, channels.goal_width)


AUTOCORRELATION_MEMORY = float(np.exp(-1.0))
"""An output's memory ends where its autocorrelation first falls below 1/e."""


@dataclass(frozen=True)
class DelayChoice:
    """Input and feedback delays chosen from a recording's correlations (``--delays auto``).

    The rule (thesis §3.3.3: the cross-correlation says how far back the inputs matter, the
    autocorrelation how many past outputs do): input delays 1..L, where L is the largest
    peak lag over the command→output pairs whose peak |correlation| is at least half the
    strongest pair's (a weak pair's peak is noise); feedback delays 1..F, where F is the
    longest lag at which an output's autocorrelation is still above 1/e, at most L (a
    slow output would otherwise ask for every lag) and at least 1.
    """

    input_reach: int
    feedback_reach: int
    reasons: dict[str, Any]

    @property
    def input_delays(self) -> tuple[int, ...]:
        return tuple(range(1, self.input_reach + 1))

    @property
    def feedback_delays(self) -> tuple[int, ...]:
        return tuple(range(1, self.feedback_reach + 1))

    def to_dict(self) -> dict[str, Any]:
        return {
            "input_delays": [1, self.input_reach],
            "feedback_delays": [1, self.feedback_reach],
            **self.reasons,
        }


def choose_delays(result: CrossCorrelation) -> DelayChoice:
    """The delays :class:`DelayChoice`'s rule picks from ``result``."""
    strength = np.abs(result.correlation).max(axis=2)
    strong = np.argwhere(strength >= 0.5 * strength.max())
    lags = {(int(i), int(j)): result.peak_lag(int(i), int(j)) for i, j in strong}
    reach = max(1, *lags.values())
    memory = [_memory(row, result.lags) for row in result.autocorrelation]
    feedback = max(1, min(reach, max(memory)))
    reasons = {
        "strong_pairs_peak_lag_samples": {
            f"{result.command_names[i]}_to_{result.output_names[j]}": lag for (i, j), lag in lags.items()
        },
        "autocorrelation_memory_samples": dict(zip(result.output_names, memory, strict=True)),
        "rule": "inputs 1..max peak lag of pairs >= half the strongest; feedback 1..min(that, 1/e memory)",
    }
    return DelayChoice(reach, feedback, reasons)


def _memory(autocorrelation: np.ndarray, lags: np.ndarray) -> int:
    """The longest lag before ``autocorrelation`` first falls below 1/e (the last lag if never;
    0 for a constant output, whose autocorrelation is 0 everywhere)."""
    below = np.nonzero(autocorrelation < AUTOCORRELATION_MEMORY)[0]
    if not below.size:
        return int(lags[-1])
    return int(lags[below[0] - 1]) if below[0] > 0 else 0
