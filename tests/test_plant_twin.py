"""Each bench behaviour the twin must show, checked against numbers derived by hand."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from tdcr.plant import MujocoTwin, TwinConfig, measure_workspace
from tdcr.plant import characterise as ch
from tdcr.plant.safety import safe_twin

DEFAULT = TwinConfig()
QUIET = dataclasses.replace(DEFAULT, tendon_friction_n=0.0, creep_stiffness_ratio=0.0)
"""No stiction, no creep: the elastic structure alone."""


def settled(config: TwinConfig, command: tuple[float, float], hold_s: float = 3.0) -> np.ndarray:
    plant = safe_twin(config)
    plant.reset()
    return ch.ramp_and_settle_mm(plant, np.array(command, dtype=float))


# --- 1. antagonistic pairs, static map -----------------------------------------------------------
def test_static_map_is_monotone_and_symmetric():
    result = ch.static_map(DEFAULT, pair=0, n_levels=9)
    figures = result.metrics()
    assert figures["monotone"]
    assert figures["asymmetry_mm"] < 1.0


def test_pairs_are_interchangeable_by_the_tendon_geometry():
    # B sits at +y as A sits at +x: pulling B by u must do to y what pulling A does to x.
    a = settled(QUIET, (5.0, 0.0))
    b = settled(QUIET, (0.0, 5.0))
    assert b[1] == pytest.approx(a[0], abs=0.5)
    assert b[2] == pytest.approx(a[2], abs=0.5)


def test_workspace_matches_constant_curvature_geometry():
    workspace = measure_workspace(DEFAULT)
    length = 1000 * DEFAULT.backbone_length_m
    lateral = settled(DEFAULT, (8.0, 0.0))
    # Documented range (SPEC; docs/twin.md measures ±66.7 mm): about ±68 mm lateral at ±8 mm.
    assert 58.0 < lateral[0] < 78.0
    assert workspace["x"][0] == pytest.approx(-workspace["x"][1], abs=1.5)
    # A constant-curvature arc of length L whose tip is displaced d sideways rises by
    # L - L sin(θ)/θ, where d = L (1 - cos θ)/θ.
    theta = brentq(lambda t: length * (1 - math.cos(t)) / t - lateral[0], 1e-6, math.pi)
    predicted_rise = length - length * math.sin(theta) / theta
    assert lateral[2] + length == pytest.approx(predicted_rise, abs=2.0)


def test_released_tendon_goes_slack_and_pulled_one_carries_the_load():
    twin = MujocoTwin(DEFAULT)
    rest = twin.reset()
    np.testing.assert_allclose(rest.tendon_tension_n, DEFAULT.pretension_n, atol=0.06)
    reading = twin.hold((8.0, 0.0), 3.0)
    tension_a, _, _, tension_d = reading.tendon_tension_n
    assert tension_a > 5 * DEFAULT.pretension_n
    assert tension_d < 0.05


# --- 2. delay ---------------------------------------------------------------------------------
def test_cross_correlation_peaks_near_eleven_samples():
    result = ch.cross_correlation(DEFAULT, n_samples=1600)
    assert abs(result.peak_lag(0, 0) - 11) <= 2
    assert abs(result.peak_lag(1, 1) - 11) <= 2


def test_extra_transport_delay_shifts_the_peak_by_the_same_samples():
    # 0.25 s more dead time at 40 Hz is 10 samples more lag.
    slower = dataclasses.replace(DEFAULT, transport_delay_s=DEFAULT.transport_delay_s + 0.25)
    base = ch.cross_correlation(DEFAULT, n_samples=1600).peak_lag(0, 0)
    shifted = ch.cross_correlation(slower, n_samples=1600).peak_lag(0, 0)
    assert abs(shifted - base - 10) <= 1


# --- 3. ringing ---------------------------------------------------------------------------------
def test_step_response_rings_like_a_lightly_damped_first_mode():
    figures = ch.step_response(DEFAULT).metrics()
    assert figures["overshoot_percent"] > 20
    assert 2.0 < figures["oscillation_hz"] < 4.0
    assert 0.03 < figures["damping_ratio"] < 0.2


def test_more_joint_damping_rings_less():
    damped = dataclasses.replace(DEFAULT, damping_time_s=4 * DEFAULT.damping_time_s)
    assert (
        ch.step_response(damped).metrics()["overshoot_percent"]
        < ch.step_response(DEFAULT).metrics()["overshoot_percent"]
    )


# --- 4. stiction ----------------------------------------------------------------------------------
def test_friction_traces_a_loop_and_none_without():
    figures = ch.hysteresis_loop(DEFAULT, step_mm=1.0).metrics()
    assert figures["loop_area_with_friction_mm2"] > 20 * figures["loop_area_without_friction_mm2"]
    assert figures["loop_area_without_friction_mm2"] < 10.0


def test_residual_at_zero_is_the_play_times_the_static_gain():
    # Friction F in the holes is a play of half-width F/k in the tendon path, so at u = 0 the
    # descending and ascending branches sit ±(F/k)·(dx/du) from the frictionless map.
    gain = (settled(QUIET, (1.0, 0.0))[0] - settled(QUIET, (-1.0, 0.0))[0]) / 2.0
    residual = ch.hysteresis_loop(DEFAULT, step_mm=1.0).metrics()["residual_at_zero_with_friction_mm"]
    assert residual == pytest.approx(DEFAULT.friction_play_mm * gain, rel=0.25)


# --- 5. creep ---------------------------------------------------------------------------------------
def test_hour_long_hold_shifts_the_rest_position_only_with_creep():
    result = ch.creep_experiment(DEFAULT, resets=2)
    figures = result.metrics()
    assert figures["rest_shift_creep_only_mm"] > 3.0
    assert figures["rest_shift_no_creep_mm"] < 0.3
    after = result.rests_mm["creep_only"][1].mean(axis=0)
    assert after[0] > 0  # the backbone remembers the +x bend it was held in


def test_creep_follows_its_time_constant():
    # The relaxing spring's reference moves as 1 - exp(-T/τ): holding τ·ln 2 gives half the
    # shift of holding 10 τ.
    frictionless = dataclasses.replace(DEFAULT, tendon_friction_n=0.0)
    tau = frictionless.creep_timeconst_s
    half = ch.creep_experiment(frictionless, hold_s=tau * math.log(2), resets=1).metrics()
    full = ch.creep_experiment(frictionless, hold_s=10 * tau, resets=1).metrics()
    assert half["rest_shift_creep_only_mm"] / full["rest_shift_creep_only_mm"] == pytest.approx(0.5, abs=0.08)


def test_hold_advances_the_clock_by_its_duration():
    twin = MujocoTwin(DEFAULT)
    twin.reset()
    start = twin.time_s
    twin.hold((4.0, 0.0), 3600.0)
    assert twin.time_s - start == pytest.approx(3600.0, abs=DEFAULT.control_period_s)


# --- 6. tracker ------------------------------------------------------------------------------------
def test_dropouts_rise_with_acceleration():
    figures = ch.dropout_statistics(DEFAULT, n_samples=2400).metrics()
    assert figures["invalid_fraction_high_accel_half"] > 3 * figures["invalid_fraction_low_accel_half"]
    assert figures["invalid_fraction_outer_half"] > figures["invalid_fraction_inner_half"]
    assert 0.005 < figures["invalid_fraction"] < 0.15


def test_same_seed_gives_bit_identical_readings():
    def rollout(seed: int) -> list:
        twin = MujocoTwin(dataclasses.replace(DEFAULT, seed=seed))
        twin.reset()
        commands = np.random.default_rng(0).uniform(-8, 8, size=(200, 2))
        return [twin.step(c) for c in commands]

    first, second, other = rollout(7), rollout(7), rollout(8)
    for a, b in zip(first, second, strict=True):
        assert a.valid == b.valid
        if a.valid:
            assert np.array_equal(a.position_mm, b.position_mm)
        assert np.array_equal(a.tendon_tension_n, b.tendon_tension_n)
    noisy = [a.position_mm - c.position_mm for a, c in zip(first, other, strict=True) if a.valid and c.valid]
    assert np.abs(noisy).max() > 0


def test_a_restored_twin_is_a_fresh_one_reseeded():
    def used_twin() -> MujocoTwin:
        """Bent, held for an hour (creep) and left at a command (stiction play, motor state)."""
        twin = MujocoTwin(DEFAULT)
        twin.reset()
        twin.hold((8.0, 8.0), 3600.0)
        for _ in range(20):
            twin.step((-8.0, 3.0))
        return twin

    def run(twin: MujocoTwin) -> tuple[list, np.ndarray]:
        readings = [twin.reset()] + [twin.step((6.0 * math.sin(k / 5), 2.0)) for k in range(60)]
        return readings, twin.tip_position_mm()

    fresh, used, again = MujocoTwin(DEFAULT), used_twin(), used_twin()
    used.restore_initial_state(5)
    # The physics of a fresh twin, bit for bit (the tracker noise does not act on it) ...
    expected = fresh.physics_state()
    for name, value in used.physics_state().items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name)
    assert (used.time_s, used.last_acceleration_m_s2) == (0.0, 0.0)
    (readings, tip), (_, fresh_tip) = run(used), run(fresh)
    np.testing.assert_array_equal(tip, fresh_tip)
    # ... and the readings of any twin restored with the same seed; another seed, other noise.
    again.restore_initial_state(5)
    for a, b in zip(readings, run(again)[0], strict=True):
        assert a.valid == b.valid and a.time_s == b.time_s
        if a.valid:
            np.testing.assert_array_equal(a.position_mm, b.position_mm)
        np.testing.assert_array_equal(a.tendon_tension_n, b.tendon_tension_n)
    other = used_twin()
    other.restore_initial_state(6)
    assert not np.array_equal(run(other)[0][0].tendon_tension_n, readings[0].tendon_tension_n)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        other.restore_initial_state(-1)


def test_tracker_noise_has_the_configured_spread():
    twin = MujocoTwin(DEFAULT)
    twin.reset()
    samples = np.array([r.position_mm for r in (twin.step((0.0, 0.0)) for _ in range(400)) if r.valid])
    # The tip is at rest: the spread is the tracker's noise.
    assert samples.std(axis=0) == pytest.approx([DEFAULT.tracker.position_noise_mm] * 3, rel=0.2)


# --- 7. gravity and external loads ------------------------------------------------------------------
def test_tip_load_deflects_linearly_and_symmetrically():
    def deflection(force_n: float) -> float:
        return settled(dataclasses.replace(QUIET, tip_load_n=(force_n, 0.0, 0.0)), (0.0, 0.0))[0]

    small, double, negative = deflection(0.01), deflection(0.02), deflection(-0.01)
    assert small > 1.0
    assert double == pytest.approx(2 * small, rel=0.05)
    assert negative == pytest.approx(-small, rel=0.02)


def test_gravity_stiffens_the_hanging_backbone():
    loaded = dataclasses.replace(QUIET, tip_load_n=(0.02, 0.0, 0.0))
    with_gravity = settled(loaded, (0.0, 0.0))[0]
    without = settled(dataclasses.replace(loaded, gravity_m_s2=0.0), (0.0, 0.0))[0]
    assert with_gravity < without


def test_wall_stops_the_tip():
    free = settled(QUIET, (8.0, 0.0))[0]
    walled = settled(dataclasses.replace(QUIET, wall_x_m=0.03), (8.0, 0.0))[0]
    assert free > 50
    # The 4 mm tip sphere touches the wall at x = 30 mm: its centre stops near 26 mm.
    assert walled == pytest.approx(30.0 - 4.0, abs=1.5)


# --- 8. variants --------------------------------------------------------------------------------------
def test_perturbed_stiffer_tube_bends_less():
    stiff = QUIET.perturbed(stiffness=0.3)
    assert stiff.youngs_modulus_pa == pytest.approx(1.3 * QUIET.youngs_modulus_pa)
    assert settled(stiff, (8.0, 0.0))[0] < settled(QUIET, (8.0, 0.0))[0] - 2.0


def test_workspace_bounds_do_not_depend_on_the_order_of_the_points():
    limit = DEFAULT.tendon_limit_mm
    grid = [(a, b) for a in (-limit, 0.0, limit) for b in (-limit, 0.0, limit)]

    def sequential(commands):  # one twin, one reset, the points held one after another
        twin = MujocoTwin(DEFAULT)
        twin.reset()
        tips = []
        for command in commands:
            twin.hold(command, 3.0)
            tips.append(twin.tip_position_mm())
        return np.array(tips)

    # With stiction, holding the points in sequence makes the bounds depend on the order ...
    forward, backward = sequential(grid), sequential(grid[::-1])
    assert np.abs(forward.min(axis=0) - backward.min(axis=0)).max() > 0.01
    # ... while each point from a reset of a fresh twin does not: any order, the same bounds.
    reversed_tips = []
    for command in grid[::-1]:
        twin = MujocoTwin(DEFAULT)
        twin.reset()
        twin.hold(command, 3.0)
        reversed_tips.append(twin.tip_position_mm())
    reversed_tips = np.array(reversed_tips)
    workspace = measure_workspace(DEFAULT)
    for i, axis in enumerate("xyz"):
        assert workspace[axis] == (reversed_tips[:, i].min(), reversed_tips[:, i].max())


PINNED_READINGS = {
    # step: (time s, tip position mm, tensions A-D N, displacements A-D mm), measured at 5409f39
    9: (4.25, [5.546649, 16.200595, -198.178839], [0.352631, 1.175503, 0.001584, -0.004925],
        [1.42808, 4.534562, -4.534562, -1.42808]),
    39: (5.0, [-37.714611, 33.946895, -189.22495], [-0.005327, 1.452851, -0.008186, 1.540381],
         [-6.530279, 5.334172, -5.334172, 6.530279]),
    79: (6.0, [-56.021296, 0.703959, -191.123099], [0.414946, 0.133372, 0.170952, -0.003198],
         [-1.06782, 0.347318, -0.347318, 1.06782]),
}  # fmt: skip


def test_single_section_twin_readings_are_pinned():
    """The default single-section twin's readings for a fixed seed and command sequence, to
    1e-6 (mm, N): multi-section support must not move them. A deliberate physics change
    updates these numbers and says why in its commit (MuJoCo's results are deterministic
    for one build; the tolerance leaves room for another CPU's last bits, not for physics)."""
    twin = MujocoTwin(TwinConfig(seed=3))
    twin.reset()
    commands = np.repeat(np.random.default_rng(7).uniform(-8, 8, (8, 2)), 10, axis=0)
    readings = [twin.step(command) for command in commands]
    assert sum(reading.valid for reading in readings) == 77
    for step, (time_s, position, tension, displacement) in PINNED_READINGS.items():
        reading = readings[step]
        assert reading.time_s == pytest.approx(time_s, abs=1e-9)
        np.testing.assert_allclose(reading.position_mm, position, atol=1e-6)
        np.testing.assert_allclose(reading.tendon_tension_n, tension, atol=1e-6)
        np.testing.assert_allclose(reading.tendon_displacement_mm, displacement, atol=1e-6)
