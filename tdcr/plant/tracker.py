"""The electromagnetic tracker and load cells of the twin: noise and invalid readings."""

from __future__ import annotations

import math

import numpy as np

from tdcr.plant.config import TrackerConfig


def dropout_probability(config: TrackerConfig, acceleration_m_s2: float, lateral_mm: float) -> float:
    """Chance that a sample is invalid, given tip acceleration and lateral tip distance."""
    accel_term = config.dropout_max_probability / (
        1.0
        + math.exp(-(acceleration_m_s2 - config.dropout_half_accel_m_s2) / config.dropout_accel_width_m_s2)
    )
    edge_term = config.dropout_edge_probability * (lateral_mm / config.dropout_edge_radius_mm) ** 4
    return min(1.0, accel_term + edge_term)


class Tracker:
    """Turns true tracked positions and tensions into measurements, with one seeded generator.

    Draws happen in a fixed order every sample (validity, position noise, tension noise),
    so the same seed and the same motion give bit-identical readings.

    Several sensors (the tip's x, y, z first, then e.g. a section joint's) are one sample of
    the field generator: one validity draw decides for all of them, from the tip's
    acceleration and lateral distance (the tip moves most, so its term is the largest), and a
    sample is invalid as a whole (``None``); every coordinate gets the same noise level.
    """

    def __init__(self, config: TrackerConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng

    def sample(
        self, true_position_mm: np.ndarray, acceleration_m_s2: float, true_tension_n: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """One reading: positions (``None`` if invalid) and measured tensions.

        ``true_position_mm`` holds every tracked coordinate, the tip's x, y, z first.
        """
        lateral = float(np.hypot(true_position_mm[0], true_position_mm[1]))
        invalid = self.rng.random() < dropout_probability(self.config, acceleration_m_s2, lateral)
        noise = self.rng.normal(0.0, self.config.position_noise_mm, true_position_mm.shape)
        tension = true_tension_n + self.rng.normal(0.0, self.config.tension_noise_n, true_tension_n.shape)
        position = None if invalid else true_position_mm + noise
        return position, tension
