"""The tracker model: dropout probability and its statistics."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.plant import TrackerConfig
from tdcr.plant.tracker import Tracker, dropout_probability


def test_dropout_probability_rises_with_acceleration_and_edge_distance():
    config = TrackerConfig()
    accelerations = np.linspace(0, 60, 50)
    by_acceleration = [dropout_probability(config, a, 0.0) for a in accelerations]
    assert np.all(np.diff(by_acceleration) > 0)
    assert by_acceleration[-1] == pytest.approx(config.dropout_max_probability, rel=1e-3)
    assert dropout_probability(config, 0.0, 68.0) > dropout_probability(config, 0.0, 10.0)


def test_half_acceleration_gives_half_the_maximum():
    config = TrackerConfig(dropout_edge_probability=0.0)
    p = dropout_probability(config, config.dropout_half_accel_m_s2, 0.0)
    assert p == pytest.approx(config.dropout_max_probability / 2)


@pytest.mark.parametrize("acceleration", [5.0, 26.0, 35.0])
def test_observed_invalid_rate_matches_the_configured_probability(acceleration):
    config = TrackerConfig()
    tracker = Tracker(config, np.random.default_rng(0))
    n = 20_000
    invalid = sum(tracker.sample(np.zeros(3), acceleration, np.zeros(4))[0] is None for _ in range(n))
    p = dropout_probability(config, acceleration, 0.0)
    sigma = np.sqrt(p * (1 - p) / n)
    assert invalid / n == pytest.approx(p, abs=5 * sigma + 1e-4)


def test_valid_sample_is_true_position_plus_noise():
    config = TrackerConfig(dropout_max_probability=0.0, dropout_edge_probability=0.0, position_noise_mm=0.0)
    position, tension = Tracker(config, np.random.default_rng(0)).sample(
        np.array([1.0, 2.0, 3.0]), 100.0, np.full(4, 0.5)
    )
    np.testing.assert_array_equal(position, [1.0, 2.0, 3.0])
    assert tension.shape == (4,)


def test_a_joint_sensor_is_read_with_the_tip_in_one_sample():
    """Tip and joint are one sample of the field generator: one validity draw for both (from
    the tip's motion), the configured noise on every coordinate, and for a single sensor the
    draws a tip-only tracker makes, bit for bit."""
    config = TrackerConfig(position_noise_mm=0.3)
    true = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    tracker = Tracker(config, np.random.default_rng(0))
    samples = [tracker.sample(true, 30.0, np.zeros(8)) for _ in range(4000)]
    valid = np.array([s[0] for s in samples if s[0] is not None])
    assert valid.shape[1] == 6
    np.testing.assert_allclose(valid.std(axis=0), 0.3, rtol=0.05)
    p = dropout_probability(config, 30.0, float(np.hypot(1.0, 2.0)))
    assert 1 - len(valid) / len(samples) == pytest.approx(p, abs=5 * np.sqrt(p * (1 - p) / len(samples)))
    assert samples[0][1].shape == (8,)
    # The tip alone: validity, then three normals, as the tracker drew before sensors were a list.
    reference = np.random.default_rng(5)
    reference.random()
    position, _ = Tracker(config, np.random.default_rng(5)).sample(true[:3], 1.0, np.zeros(4))
    np.testing.assert_array_equal(position, true[:3] + reference.normal(0.0, 0.3, 3))
