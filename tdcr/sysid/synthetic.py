"""Synthetic NARX models whose behaviour is known exactly: for tests, benchmarks and checks."""

from __future__ import annotations

import numpy as np

from tdcr.plant.interface import endoscope_channels
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser

WORKSPACE_MM = {"x": [-70.0, 70.0], "y": [-70.0, 70.0], "z": [-200.0, -160.0]}
ENDOSCOPE_GAIN = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
""":func:`linear_narx`'s default static gain (normalised): x follows motor A, y motor B, z
stays where it is."""
COMMAND_LIMIT_MM = 8.0
"""Every input of :func:`linear_narx` spans ±8 mm."""
OUTPUT_RANGE_MM = 70.0
"""Every output of a :func:`linear_narx` with a given gain spans ±70 mm."""


def linear_narx(pole: float = 0.7, gain: np.ndarray | None = None) -> NarxModel:
    """A NARX network that is exactly linear in normalised units.

    ``y[t] = pole·y[t-1] + (1 - pole)·(G·u[t-1] + c)`` with ``c = (1 − G·1)/2`` (a zero command
    settles every output at mid-range): hidden units come in pairs relu(z), relu(-z), so the
    ReLU layer passes z through unchanged. Its steady state at command u is ``G·u + c``.

    Without ``gain`` it is the endoscope's (2 inputs, 3 outputs, the endoscope's channels):
    steady state at command u (mm): x = 70·u_A/8, y = 70·u_B/8, z = -180 mm. With a gain
    (n_outputs, n_inputs) every input spans ±8 mm, every output ±70 mm, and the channels
    are generic (``u1…``, ``y1…``).
    """
    endoscope = gain is None
    gain = ENDOSCOPE_GAIN if endoscope else np.asarray(gain, dtype=float)
    if gain.ndim != 2 or not np.all(np.isfinite(gain)):
        raise ValueError(f"gain must be a finite (n_outputs, n_inputs) matrix. Got shape {gain.shape}")
    n_outputs, n_inputs = gain.shape
    n_regressors = n_inputs + n_outputs
    structure = NarxStructure(
        input_delays=(1,),
        feedback_delays=(1,),
        hidden=2 * n_regressors,
        n_inputs=n_inputs,
        n_outputs=n_outputs,
    )
    linear = np.hstack([(1 - pole) * gain, pole * np.eye(n_outputs)])
    bias = (1 - pole) * (0.5 * (1 - gain.sum(axis=1)))
    w1 = np.vstack([np.eye(n_regressors), -np.eye(n_regressors)])
    weights = NarxWeights(w1=w1, b1=np.zeros(2 * n_regressors), w2=np.hstack([linear, -linear]), b2=bias)
    u_limit = np.full(n_inputs, COMMAND_LIMIT_MM)
    if endoscope:
        y_low = np.array([bounds[0] for bounds in WORKSPACE_MM.values()])
        y_high = np.array([bounds[1] for bounds in WORKSPACE_MM.values()])
        metadata = {
            "workspace_mm": WORKSPACE_MM,
            "rest_position_mm": [0.0, 0.0, -180.0],
            "channels": endoscope_channels().to_dict(),
        }
    else:
        y_low, y_high, metadata = (
            np.full(n_outputs, -OUTPUT_RANGE_MM),
            np.full(n_outputs, OUTPUT_RANGE_MM),
            {},
        )
    return NarxModel(structure, Normaliser(-u_limit, u_limit, y_low, y_high), weights, metadata)
