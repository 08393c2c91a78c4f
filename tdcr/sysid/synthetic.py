"""Synthetic NARX models whose behaviour is known exactly: for tests, benchmarks and checks."""

from __future__ import annotations

import numpy as np

from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser

WORKSPACE_MM = {"x": [-70.0, 70.0], "y": [-70.0, 70.0], "z": [-200.0, -160.0]}


def linear_narx(pole: float = 0.7) -> NarxModel:
    """A NARX network that is exactly linear in normalised units.

    ``y[t] = pole·y[t-1] + (1 - pole)·(u_A[t-1], u_B[t-1], 0.5)``: hidden units come in
    pairs relu(z), relu(-z), so the ReLU layer passes z through unchanged. Steady state
    at command u (mm): x = 70·u_A/8, y = 70·u_B/8, z = -180 mm.
    """
    structure = NarxStructure(input_delays=(1,), feedback_delays=(1,), hidden=10)
    linear = np.zeros((3, 5))
    linear[0, 0] = linear[1, 1] = 1 - pole
    linear[:, 2:] = pole * np.eye(3)
    bias = np.array([0.0, 0.0, 0.5 * (1 - pole)])
    w1 = np.vstack([np.eye(5), -np.eye(5)])
    weights = NarxWeights(w1=w1, b1=np.zeros(10), w2=np.hstack([linear, -linear]), b2=bias)
    norm = Normaliser(
        np.array([-8.0, -8.0]),
        np.array([8.0, 8.0]),
        np.array([-70.0, -70.0, -200.0]),
        np.array([70.0, 70.0, -160.0]),
    )
    return NarxModel(
        structure, norm, weights, {"workspace_mm": WORKSPACE_MM, "rest_position_mm": [0.0, 0.0, -180.0]}
    )
