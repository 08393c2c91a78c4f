"""The plant protocol: command checking, clipping, refusal, invalid readings, divergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tdcr.plant import (
    InvalidCommandError,
    MujocoTwin,
    PlantDivergenceError,
    PlantNotReadyError,
    TrackerConfig,
    TwinConfig,
    endoscope_channels,
)
from tdcr.plant.interface import Channel, Channels, check_command
from tdcr.plant.twin import pair_to_tendons

CHANNELS = endoscope_channels()
FOUR_MOTORS = Channels(
    commands=tuple(Channel(f"{pair}{section}", "mm") for section in (1, 2) for pair in "AB"),
    tendons=tuple(f"{t}{section}" for section in (1, 2) for t in "ABCD"),
    outputs=tuple(
        Channel(f"{axis}{suffix}", "mm", sensor)
        for sensor, suffix in (("tip", ""), ("joint", "_joint"))
        for axis in "xyz"
    ),
)


def test_in_range_command_passes_unchanged():
    sent, clipped = check_command([3.0, -7.5], 8.0, False, CHANNELS)
    np.testing.assert_array_equal(sent, [3.0, -7.5])
    assert not clipped


def test_out_of_range_command_is_clipped_to_the_limit():
    sent, clipped = check_command([12.0, -9.0], 8.0, False, CHANNELS)
    np.testing.assert_array_equal(sent, [8.0, -8.0])
    assert clipped


def test_strict_mode_refuses_out_of_range():
    with pytest.raises(InvalidCommandError, match="exceeds the tendon limit"):
        check_command([8.5, 0.0], 8.0, True, CHANNELS)


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, math.inf], [-math.inf, 1.0]])
def test_non_finite_commands_are_refused(bad):
    with pytest.raises(InvalidCommandError, match="finite"):
        check_command(bad, 8.0, False, CHANNELS)


@pytest.mark.parametrize("bad", [[1.0], [1.0, 2.0, 3.0], "ab", None])
def test_wrong_shape_commands_are_refused(bad):
    with pytest.raises(InvalidCommandError):
        check_command(bad, 8.0, False, CHANNELS)


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4))
def test_check_command_either_refuses_or_stays_within_limits(values):
    try:
        sent, _ = check_command(values, 8.0, False, CHANNELS)
    except InvalidCommandError:
        return
    assert sent.shape == (2,)
    assert np.all(np.abs(sent) <= 8.0)


def test_commands_have_one_value_per_motor_of_the_channels():
    sent, clipped = check_command([1.0, -2.0, 9.0, 0.5], 8.0, False, FOUR_MOTORS)
    np.testing.assert_array_equal(sent, [1.0, -2.0, 8.0, 0.5])
    assert clipped
    with pytest.raises(InvalidCommandError, match=r"shape \(4,\) \(motors A1, B1, A2, B2 in mm\)"):
        check_command([1.0, 2.0], 8.0, False, FOUR_MOTORS)


def test_channels_say_their_widths_and_round_trip_through_json():
    assert (FOUR_MOTORS.n_commands, FOUR_MOTORS.n_tendons, FOUR_MOTORS.n_outputs) == (4, 8, 6)
    assert FOUR_MOTORS.goal_width == 3  # the tip's coordinates; the joint sensor's are observed
    assert CHANNELS.goal_width == 3 and CHANNELS.output_names == ("x", "y", "z")
    assert Channels.from_dict(FOUR_MOTORS.to_dict()) == FOUR_MOTORS
    with pytest.raises(ValueError, match="distinct names"):
        Channels(commands=(Channel("A", "mm"), Channel("A", "mm")), tendons=("A",), outputs=CHANNELS.outputs)
    with pytest.raises(ValueError, match="channels must be"):
        Channels.from_dict({"commands": [{"name": "A"}], "tendons": ["A"], "outputs": []})


def test_antagonistic_pairs_mirror_commands():
    np.testing.assert_array_equal(pair_to_tendons(np.array([2.0, -3.0])), [2.0, -3.0, 3.0, -2.0])


def test_step_before_reset_is_refused():
    with pytest.raises(PlantNotReadyError, match="reset"):
        MujocoTwin().step((0.0, 0.0))


def test_twin_counts_clipped_commands_and_flags_them():
    twin = MujocoTwin()
    twin.reset()
    readings = [twin.step(command) for command in [(9.0, 0.0), (1.0, 1.0), (0.0, -20.0)]]
    assert [r.clipped for r in readings] == [True, False, True]
    assert twin.clip_count == 2
    np.testing.assert_array_equal(readings[2].command_mm, [0.0, -8.0])


def test_refused_command_sends_nothing():
    twin = MujocoTwin()
    twin.reset()
    time_before, qpos_before = twin.time_s, twin.data.qpos.copy()
    with pytest.raises(InvalidCommandError):
        twin.step((math.nan, 0.0))
    assert twin.time_s == time_before
    np.testing.assert_array_equal(twin.data.qpos, qpos_before)


def test_strict_twin_refuses_instead_of_clipping():
    twin = MujocoTwin(strict=True)
    twin.reset()
    with pytest.raises(InvalidCommandError):
        twin.step((8.01, 0.0))
    assert twin.clip_count == 0


def test_invalid_reading_has_no_position():
    config = TwinConfig(tracker=TrackerConfig(dropout_max_probability=1.0, dropout_half_accel_m_s2=-1e3))
    twin = MujocoTwin(config)
    reading = twin.reset()
    assert not reading.valid
    assert reading.position_mm is None
    assert np.all(np.isfinite(reading.tendon_tension_n))


def test_divergence_raises_and_requires_reset():
    twin = MujocoTwin()
    twin.reset()
    twin.data.qvel[:] = 1e30
    with pytest.raises(PlantDivergenceError, match="diverged"):
        twin.step((0.0, 0.0))
    with pytest.raises(PlantNotReadyError):
        twin.step((0.0, 0.0))
    reading = twin.reset()
    assert np.all(np.isfinite(twin.data.qpos))
    assert reading.tendon_tension_n.min() > 0
