"""Correlation analysis of a recording (thesis fig. 3.8): it justifies the NARX delays."""

from __future__ import annotations

import numpy as np

from tdcr.errors import TdcrError
from tdcr.plant.correlation import CrossCorrelation, correlations
from tdcr.sysid.recording import Recording


def correlation_analysis(recording: Recording, max_lag: int = 40) -> CrossCorrelation:
    """Autocorrelation of each tip axis, cross-correlation of commands A, B with each axis.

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
    return correlations(recording.commands_mm, positions, max_lag)
