"""Shared fixtures: small exactly-known models and plants that tests can reason about."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.plant import Plant, PlantLimits, Reading
from tdcr.sysid.narx import NarxModel, NarxStructure, NarxWeights, Normaliser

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


@pytest.fixture
def linear_model() -> NarxModel:
    return linear_narx()


class ScriptedPlant(Plant):
    """A plant double: the tip follows the command instantly (x = 5·A, y = 5·B mm); invalid
    readings at chosen step indices; every command sent is recorded."""

    def __init__(self, invalid_steps: set[int] | None = None, step_seconds: float = 0.0) -> None:
        self.invalid_steps = invalid_steps or set()
        self.step_seconds = step_seconds
        self.sent: list[np.ndarray] = []
        self.steps = 0
        self.resets = 0

    @property
    def limits(self) -> PlantLimits:
        return PlantLimits(40.0, 8.0, 10.0, {"x": (-40.0, 40.0), "y": (-40.0, 40.0), "z": (-200.0, -190.0)})

    def _reading(self, command: np.ndarray, valid: bool) -> Reading:
        position = np.array([5 * command[0], 5 * command[1], -195.0]) if valid else None
        return Reading(self.steps * 0.025, position, np.zeros(4), np.full(4, 0.15), command.copy())

    def reset(self) -> Reading:
        self.resets += 1
        return self._reading(np.zeros(2), True)

    def step(self, command) -> Reading:
        import time

        if self.step_seconds:
            time.sleep(self.step_seconds)
        command = np.clip(np.asarray(command, dtype=float), -8, 8)
        self.sent.append(command)
        self.steps += 1
        return self._reading(command, self.steps not in self.invalid_steps)
