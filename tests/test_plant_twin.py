"""Each bench behaviour the twin must show, checked against numbers derived by hand."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hinge_statics import moment_arm
from scipy.optimize import brentq

from tdcr.plant import MujocoTwin, TrackerConfig, TwinConfig, measure_workspace
from tdcr.plant import characterise as ch
from tdcr.plant.safety import safe_twin

DEFAULT = TwinConfig()
QUIET = dataclasses.replace(DEFAULT, tendon_friction_n=0.0, creep_stiffness_ratio=0.0)
"""No stiction, no creep: the elastic structure alone."""
STATIC = dataclasses.replace(
    QUIET,
    gravity_m_s2=0.0,
    transport_delay_s=0.0,
    tracker=TrackerConfig(
        position_noise_mm=0.0, dropout_max_probability=0.0, dropout_edge_probability=0.0, tension_noise_n=0.0
    ),
)
"""No gravity, delay or tracker noise either: the hinge chain and its tendons alone."""
SETTLED_M = 1e-6
"""What is left of the settling after a 6 s hold from a reset (m): 0.001 mm."""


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


def test_a_pull_bends_the_chain_onto_the_arc_its_hinges_discretise():
    """Gravity, friction, creep, delay and noise off, a pull on A bends the backbone into one
    curvature: every hinge turns by the same θ, the tip is where the closed form of a chain of
    hinges at segment midpoints puts it, and κ = M/EI of the load cells' tensions is θ/l to
    the kinked chords' moment arm.

    Tolerances, derived:
    * The chain is the trapezoidal rule of the arc of curvature θ/l and bend Θ = nθ, which sums
      e^{iκs} to the arc's end times (θ/2)·cot(θ/2), exactly; the tip lies there to the
      settling, SETTLED_M (+ the MJCF's 6 significant digits, 1e-7 m), and hinges that
      differed by more than SETTLED_M/l would move it by more.
    * Each hinge balances EI/l·θ against Σ T·moment_arm(a, θ) of the tendons (A at +r, D at
      -r, B and C on the neutral axis): the θ that balances the measured tensions is the
      twin's to SETTLED_M/l.
    * The arc of κ = r(T_A − T_D)/EI: its end is a relative ε = θ/(κl) − 1 of a bend off,
      which moves the tip by at most ε·Θ·L/2, plus the trapezoidal term chord·(1 − (θ/2)cot(θ/2)).
      ε ≈ l·θ/4·ΣT / (r(T_A − T_D)): each chord passes its kinked hinge at a + l·θ/4 − a·θ²/8,
      so the first-order ε holds to a relative a·θ/(2l) ≈ 1 % (3 % asserted).
    """
    twin = MujocoTwin(STATIC)
    twin.reset()
    reading = twin.hold((6.0, 0.0), 6.0)
    tip = reading.position_mm[[0, 2]] / 1000.0
    segment, length = STATIC.segment_length_m, STATIC.backbone_length_m
    hinges = twin.data.qpos.reshape(-1, 2)
    assert np.abs(hinges[:, 0]).max() < 1e-12  # planar: the x hinges stay at 0
    turns = -hinges[:, 1]
    assert np.ptp(turns) <= SETTLED_M / segment
    theta = turns.mean()
    bend = STATIC.n_segments * theta
    arc = length / bend * np.array([1 - math.cos(bend), -math.sin(bend)])
    assert np.linalg.norm(tip - arc * theta / 2 / math.tan(theta / 2)) <= SETTLED_M + 1e-7
    # The moment balance of one hinge with the measured tensions.
    tensions = reading.tendon_tension_n
    offsets = STATIC.tendon_offset_m * np.array([1.0, 0.0, 0.0, -1.0])  # x offsets of A, B, C, D
    stiffness = STATIC.joint_stiffness_nm_rad

    def balance(turn: float) -> float:
        return stiffness * turn - sum(
            t * moment_arm(a, turn, segment / 2) for t, a in zip(tensions, offsets, strict=True)
        )

    assert brentq(balance, 0.0, 0.2) == pytest.approx(theta, abs=SETTLED_M / segment)
    # The constant-curvature arc of the tensions.
    moment = STATIC.tendon_offset_m * (tensions[0] - tensions[3])
    kappa = moment / STATIC.bending_stiffness_nm2
    epsilon = theta / (kappa * segment) - 1
    first_order = segment * theta / 4 * tensions.sum() / moment
    assert epsilon == pytest.approx(first_order, rel=0.03)
    assert 0.005 < epsilon < 0.05
    chord = 2 * math.sin(kappa * length / 2) / kappa
    trapezoid = chord * (1 - kappa * segment / 2 / math.tan(kappa * segment / 2))
    expected = np.array([1 - math.cos(kappa * length), -math.sin(kappa * length)]) / kappa
    assert np.linalg.norm(tip - expected) <= trapezoid + epsilon * bend * length / 2 + SETTLED_M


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
    # step: (time s, tip position mm, tensions A-D N, displacements A-D mm). Measured when the
    # hinges moved from the segments' tops to their midpoints (the chain converges to the
    # continuous rod, benchmarks/continuous_rod.py), the readings to their own time (kinematics
    # after the step, not 2.5 ms before it) and the transport delay from 0.175 to 0.185 s (the
    # 11-sample cross-correlation peak kept): issue 24 item 5.
    9: (4.25, [4.526357, 13.128478, -198.672595], [0.336086, 1.119520, 0.001584, -0.004925],
        [1.324080, 4.204331, -4.204331, -1.324080]),
    39: (5.0, [-34.342394, 33.502100, -190.179085], [-0.005327, 1.382618, -0.008186, 1.467116],
         [-6.279008, 5.369449, -5.369449, 6.279008]),
    79: (6.0, [-52.182153, -3.280442, -192.042220], [0.329105, 0.158090, 0.133331, -0.003198],
         [-1.274678, 0.255071, -0.255071, 1.274678]),
}  # fmt: skip


def test_single_section_twin_readings_are_pinned():
    """The default single-section twin's readings for a fixed seed and command sequence, to
    1e-6 (mm, N): multi-section support must not move them. A deliberate physics change
    updates these numbers and says why, in PINNED_READINGS' comment (MuJoCo's results are deterministic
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
