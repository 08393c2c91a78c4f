"""The two-section twin (examples/two_section.json): its statics against constant curvature
per section, the coupling its tendon routing implies, its widths through the safety layer,
determinism, and the single-section twin left as it was.

Planar cases throughout the statics: pair A1 (at 0°) bends the proximal section toward +x;
the distal command (u, -u) pulls A2 (45°) and C2 (-45°) and releases B2 and D2, so the
distal section bends toward +x too, and every y hinge is all that moves (x hinges stay 0).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from hinge_statics import chord, moment_arm
from scipy import optimize

from tdcr.plant import InvalidCommandError, MujocoTwin, TrackerConfig, TwinConfig
from tdcr.plant import characterise as ch
from tdcr.plant.dropouts import dropout_statistics
from tdcr.plant.interface import endoscope_channels
from tdcr.plant.mjcf import build_mjcf
from tdcr.plant.safety import safe_twin
from tdcr.plant.sections import (
    pull_directions,
    resolve_sections,
    tendon_routes,
    twin_channels,
    workspace_commands,
)
from tdcr.plant.sweep import steady_state_sweep
from tdcr.plant.twin import measure_workspace, pair_to_tendons

EXAMPLE = TwinConfig.load(Path(__file__).parents[1] / "examples" / "two_section.json")
SILENT = TrackerConfig(
    position_noise_mm=0.0, dropout_max_probability=0.0, dropout_edge_probability=0.0, tension_noise_n=0.0
)
STATIC = dataclasses.replace(
    EXAMPLE,
    gravity_m_s2=0.0,
    tendon_friction_n=0.0,
    creep_stiffness_ratio=0.0,
    transport_delay_s=0.0,
    tracker=SILENT,
)
"""Gravity, friction, creep, delay and noise off: the elastic structure and the tendons alone."""
SMALL = dataclasses.replace(
    EXAMPLE,
    n_segments=6,
    sections=tuple(dataclasses.replace(s, n_segments=3) for s in EXAMPLE.sections),
)
"""The example with 3 segments per section: the same widths, cheap to build and measure."""
SETTLE_S = 6.0
"""Hold after a reset before a static state is read: the tip moves < 0.001 mm after it."""
SETTLED_M = 1e-6
"""What is left of the settling in a static position (m): 0.001 mm."""


def settle(config: TwinConfig, command: tuple[float, ...]) -> tuple[MujocoTwin, np.ndarray, np.ndarray]:
    """The twin after a reset and a hold of ``command``, with the reading's (x, z) of the
    joint and the tip (m) and its tensions (N)."""
    twin = MujocoTwin(config)
    twin.reset()
    reading = twin.hold(command, SETTLE_S)
    position = reading.position_mm / 1000.0
    points = np.array([[position[3], position[5]], [position[0], position[2]]])
    return twin, points, reading.tendon_tension_n


def section_bends(twin: MujocoTwin) -> np.ndarray:
    """Each section's bend angle toward +x (rad): minus the sum of its y-hinge angles."""
    y_hinges = twin.data.qpos.reshape(-1, 2)[:, 1]
    return np.array(
        [-y_hinges[s.first_segment - 1 : s.last_segment].sum() for s in resolve_sections(twin.config)]
    )


# --- closed forms -------------------------------------------------------------------------------
def _direction(angle: float) -> np.ndarray:
    """Unit tangent in the x-z plane, ``angle`` from -z toward +x."""
    return np.array([math.sin(angle), -math.cos(angle)])


def _rotation(angle: float) -> np.ndarray:
    return np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])


def constant_curvature(curvatures: list[float], lengths: list[float]) -> np.ndarray:
    """Ends (x, z) of consecutive circular arcs hanging from the origin along -z (m)."""
    point, heading, ends = np.zeros(2), 0.0, []
    for kappa, length in zip(curvatures, lengths, strict=True):
        turn = kappa * length
        local = np.array([(1 - math.cos(turn)) / kappa, -math.sin(turn) / kappa])
        point = point + _rotation(heading) @ local
        heading += turn
        ends.append(point)
    return np.array(ends)


def load_curvatures(config: TwinConfig, tensions: np.ndarray) -> list[float]:
    """Curvature of each section implied by the tendon load, M/EI, with M = r·Σ T·u_x over
    every tendon that passes the section (its own and the more distal sections')."""
    r = config.tendon_offset_m
    routes = tendon_routes(config)
    return [
        r
        * sum(
            t * route.direction[0]
            for t, route in zip(tensions, routes, strict=True)
            if route.last_segment >= s.last_segment
        )
        / s.bending_stiffness_nm2
        for s in resolve_sections(config)
    ]


def _segment_half(config: TwinConfig) -> float:
    lengths = {s.segment_length_m for s in resolve_sections(config)}
    assert len(lengths) == 1, "the chain statics here assume one segment length"
    return lengths.pop() / 2


def hinge_chain(turns: np.ndarray, config: TwinConfig) -> np.ndarray:
    """Ends (x, z) of each section of the twin's hinge chain (m) when every hinge of section k
    turns by ``turns[k]`` toward +x: a hinge at the middle of each segment, so from the holder
    half a segment straight, then per segment: turn, a whole segment, ..., and half a segment to
    the tip (the section ends at its last spacer)."""
    point, heading, ends = np.zeros(2), 0.0, []
    half = _segment_half(config)
    for turn, section in zip(turns, resolve_sections(config), strict=True):
        for _ in range(section.n_segments):
            point = point + half * _direction(heading)
            heading += turn
            point = point + half * _direction(heading)
        ends.append(point)
    return np.array(ends)


def chain_statics(config: TwinConfig, command_mm: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The exact statics of the twin's hinge chain (gravity off, planar in x-z): each section's
    hinge turn toward +x (rad) and every tendon's tension (N), from the commands alone.

    Tendon j, ``a_j`` = r·u_x off the axis, passes every hinge of the sections up to its own;
    its length changes by Σ_s n_s·(chord(a_j, θ_s) − l) and its tension is
    max(0, T0 + k_t·(pull + that change)); each hinge of section s balances EI/l·θ_s against
    Σ T_j·moment_arm(a_j, θ_s) of the tendons that pass it (one chord per hinge, so this is
    the stationary point of the chain's energy). Solved by Newton iteration (SciPy's hybrid
    method) from the straight chain."""
    sections, routes = resolve_sections(config), tendon_routes(config)
    half = _segment_half(config)
    r, k_t, t0 = config.tendon_offset_m, config.tendon_stiffness_n_m, config.pretension_n
    pulls = pair_to_tendons(np.array(command_mm, dtype=float)) / 1000.0
    offsets = [r * route.direction[0] for route in routes]
    passes = [[route.last_segment >= s.last_segment for s in sections] for route in routes]

    def tensions(turns: np.ndarray) -> np.ndarray:
        change = [
            sum(
                s.n_segments * (chord(a, t, half) - 2 * half)
                for s, t, p in zip(sections, turns, row, strict=True)
                if p
            )
            for a, row in zip(offsets, passes, strict=True)
        ]
        return np.maximum(0.0, t0 + k_t * (pulls + np.array(change)))

    def residual(turns: np.ndarray) -> np.ndarray:
        tension = tensions(turns)
        return np.array(
            [
                s.joint_stiffness_nm_rad * turns[k]
                - sum(
                    tension[j] * moment_arm(offsets[j], turns[k], half)
                    for j in range(len(routes))
                    if passes[j][k]
                )
                for k, s in enumerate(sections)
            ]
        )

    turns = optimize.fsolve(residual, np.zeros(len(sections)), xtol=1e-13)
    assert np.abs(residual(turns)).max() < 1e-12
    return turns, tensions(turns)


# --- 1. statics ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command", [(6.0, 0.0, 6.0, -6.0), (-6.0, 0.0, 6.0, -6.0)], ids=["C-shape", "S-shape"]
)
def test_each_section_bends_with_the_constant_curvature_its_tendon_load_implies(command):
    """With gravity, friction, creep, delay and noise off, a constant pull per section gives
    each section one curvature: every hinge of a section turns alike, by what the exact
    statics of the hinge chain give (:func:`chain_statics`), and the joint and tip lie near
    the arcs of κ = M/EI of the tensions the load cells read.

    Tolerances, derived:
    * Settling: a static position is left with SETTLED_M; a hinge that turned by more than
      SETTLED_M/l from another would move the point a segment away by more, so the turns
      agree with each other and with the chain statics to SETTLED_M/l, the tensions to the
      path change that implies, k_t·n·r·SETTLED_M/l, and the points with the chain walked
      with the solved turns to SETTLED_M (+ the MJCF's 6 significant digits, 1e-7 m).
    * The arcs: a chain of hinges at segment midpoints turning by θ = κl is the trapezoidal
      rule of the arc, which sums e^{iκs} to the arc's chord times (θ/2)·cot(θ/2), exactly: it
      misses each section's end by chord·(1 − (θ/2)cot(θ/2)) ≈ chord·θ²/12.
    * The twin's hinges turn by θ, not κl: a chord across a kinked hinge passes it at
      a + l·θ/4 (:func:`moment_arm`), not at a = r·u_x, so every taut tendon adds T·l·θ/4 to
      M = Σ T·a, a relative ε = θ/(κl) − 1 of a few % (more where the moments nearly cancel,
      the S-shape's proximal section). A relative turn error ε moves a section's end by at most
      ε·Θ·L/2 (Σ over its hinges of their distance to the end, n·L/2, times ε·θ) and turns
      its end by ε·Θ, which swings the distal section, length L₂, by ε₁Θ₁L₂ more.
    """
    twin, points, tensions = settle(STATIC, command)
    kappas = load_curvatures(STATIC, tensions)
    sections = resolve_sections(STATIC)
    lengths = [s.length_m for s in sections]
    segment = sections[0].segment_length_m
    hinges = twin.data.qpos.reshape(-1, 2)
    assert np.abs(hinges[:, 0]).max() < 1e-12  # planar: x hinges stay 0
    turns = np.array([-hinges[s.first_segment - 1 : s.last_segment, 1] for s in sections])
    # One turn per section, the one the chain statics give, with their tensions ...
    assert np.ptp(turns, axis=1).max() <= SETTLED_M / segment
    solved, solved_tensions = chain_statics(STATIC, command)
    np.testing.assert_allclose(turns.mean(axis=1), solved, atol=SETTLED_M / segment)
    path = STATIC.tendon_stiffness_n_m * STATIC.n_segments * STATIC.tendon_offset_m * SETTLED_M / segment
    np.testing.assert_allclose(tensions, solved_tensions, atol=path)
    # ... and the points of that chain.
    chain = hinge_chain(solved, STATIC)
    assert np.linalg.norm(points - chain, axis=1).max() <= SETTLED_M + 1e-7
    # The arcs of κ = M/EI: the trapezoidal rule's term and the kinked chords' moment arm.
    thetas = [abs(k) * segment for k in kappas]
    chords = [2 * math.sin(abs(k) * length / 2) / abs(k) for k, length in zip(kappas, lengths, strict=True)]
    discretisation = [c * (1 - t / 2 / math.tan(t / 2)) for c, t in zip(chords, thetas, strict=True)]
    bends = [abs(k) * length for k, length in zip(kappas, lengths, strict=True)]
    epsilon = [abs(t.mean() / (k * segment) - 1) for t, k in zip(turns, kappas, strict=True)]
    assert min(epsilon) > 0.005 and max(epsilon) < 0.15  # a few %, as the moment arm predicts
    joint_arm = epsilon[0] * bends[0] * lengths[0] / 2
    tip_arm = joint_arm + epsilon[0] * bends[0] * lengths[1] + epsilon[1] * bends[1] * lengths[1] / 2
    arcs = constant_curvature(kappas, lengths)
    assert np.linalg.norm(points[0] - arcs[0]) <= discretisation[0] + joint_arm + SETTLED_M
    assert np.linalg.norm(points[1] - arcs[1]) <= sum(discretisation) + tip_arm + SETTLED_M


def test_a_distal_pull_bends_the_proximal_section_through_which_its_tendons_run():
    """Pulling the distal pair alone: its tendons pass the proximal section at the same offset,
    so their tension bends it too, held back by its own tendons (displacement-held at 0, the
    one on the outside stretched by about r·Θ₁). The chain statics (:func:`chain_statics`)
    give both bends from the commands alone; the twin's agree to its settling (SETTLED_M/l
    per hinge, n·SETTLED_M/l per section)."""
    command = (0.0, 0.0, 8.0, -8.0)
    twin, points, _ = settle(STATIC, command)
    measured = section_bends(twin)
    predicted = chain_statics(STATIC, command)[0] * [s.n_segments for s in resolve_sections(STATIC)]
    np.testing.assert_allclose(measured, predicted, atol=STATIC.n_segments * SETTLED_M / 0.01)
    # By the numbers: the proximal section bends by 45 % of the distal one, and the joint moves
    # sideways about a fifth as far as the tip does (0.22).
    assert 0.40 < measured[0] / measured[1] < 0.50
    assert 0.15 < points[0][0] / points[1][0] < 0.30


def test_a_proximal_pull_bends_the_held_distal_section_back_unless_its_pair_pays_out():
    """Pulling A1 alone shortens the distal tendons' path on the +x side by about r·cos45°·Θ₁
    and lengthens it on the -x side by about as much; displacement-held at 0, the stretched
    ones pull the distal section back toward -x (an S-shape, by as much as the chain statics
    give, to the settling). Commanding the distal pair to pay that out, (c, -c) with
    c = r·cos45°·Θ₁, leaves the distal tendons at equal tensions: the distal section stays
    straight and turns rigidly with the joint. Tolerances: across n kinked chords a tendon at
    ±a is shortened by n·(aθ ± lθ²/8) (:func:`chord`), so after the pay-out both sides are
    slack by n·l·θ₁²/8 and every distal tendon sits k_t·n·l·θ₁²/8 (≈ 18 mN) below T0 (as the
    chain statics give, to the settling); equal, their moments on the straight distal hinges
    cancel: |Θ₂| within the settling, the tip on the joint's tangent to 0.1 mm (the
    proximal-section chords' θ² terms; L₂·|Θ₂| is far less)."""
    held = (8.0, 0.0, 0.0, 0.0)
    counts = np.array([s.n_segments for s in resolve_sections(STATIC)])
    settling = STATIC.n_segments * SETTLED_M / 0.01
    twin, _, _ = settle(STATIC, held)
    measured = section_bends(twin)
    np.testing.assert_allclose(measured, chain_statics(STATIC, held)[0] * counts, atol=settling)
    assert measured[1] < -0.5 * measured[0] < 0  # bent back by more than half the proximal bend
    # The pay-out that keeps the distal tendons' length: a fixed point of c = r·cos45°·Θ₁(c).
    per_rad_mm = 1000.0 * STATIC.tendon_offset_m * math.cos(math.pi / 4)
    payout = 0.0
    for _ in range(50):
        theta1 = chain_statics(STATIC, (8.0, 0.0, payout, -payout))[0][0] * counts[0]
        payout, previous = per_rad_mm * theta1, payout
        if abs(payout - previous) < 1e-9:
            break
    command = (8.0, 0.0, payout, -payout)
    turns, solved_tensions = chain_statics(STATIC, command)
    twin, points, tensions = settle(STATIC, command)
    bends = section_bends(twin)
    assert bends[0] == pytest.approx(theta1, abs=settling)
    assert abs(bends[1]) < settling
    slack_n = STATIC.tendon_stiffness_n_m * counts[0] * 2 * _segment_half(STATIC) * turns[0] ** 2 / 8
    path = STATIC.tendon_stiffness_n_m * STATIC.n_segments * STATIC.tendon_offset_m * SETTLED_M / 0.01
    np.testing.assert_allclose(tensions, solved_tensions, atol=path)
    np.testing.assert_allclose(tensions[4:], STATIC.pretension_n - slack_n, atol=0.1 * slack_n)
    # Rigid: the tip lies on the joint's tangent, one distal length further.
    tangent = _direction(bends[0])
    np.testing.assert_allclose(points[1], points[0] + STATIC.sections[1].length_m * tangent, atol=1e-4)


def test_the_b_pairs_do_to_y_what_the_a_pairs_do_to_x():
    """The twin with gravity, friction and creep: turned by 90° about the axis, B1 sits where A1
    was and the distal pull (u, u) where (u, -u) was."""
    quiet = dataclasses.replace(EXAMPLE, tracker=SILENT)
    x_bent = settle(quiet, (5.0, 0.0, 5.0, -5.0))[0].tip_position_mm()
    y_bent = settle(quiet, (0.0, 5.0, 5.0, 5.0))[0].tip_position_mm()
    np.testing.assert_allclose([y_bent[1], y_bent[2]], [x_bent[0], x_bent[2]], atol=0.5)
    assert abs(y_bent[0]) < 0.5


# --- 2. widths ----------------------------------------------------------------------------------
def test_channels_name_a_motor_per_pair_and_a_sensor_at_the_joint():
    channels = twin_channels(EXAMPLE)
    assert channels.command_names == ("A1", "B1", "A2", "B2")
    assert channels.tendons == ("A1", "B1", "C1", "D1", "A2", "B2", "C2", "D2")
    assert channels.output_names == ("x", "y", "z", "x_joint", "y_joint", "z_joint")
    assert channels.goal_width == 3
    assert twin_channels(dataclasses.replace(EXAMPLE, joint_sensor=False)).output_names == ("x", "y", "z")
    assert twin_channels(TwinConfig()) == endoscope_channels()
    # Pulling A2 (45°) bends toward (1, 1)/√2; the distal holes sit between the proximal ones.
    np.testing.assert_allclose(pull_directions(EXAMPLE)[2], [math.sqrt(0.5)] * 2)
    angles = sorted(
        math.degrees(math.atan2(r.direction[1], r.direction[0])) % 360 for r in tendon_routes(EXAMPLE)
    )
    np.testing.assert_allclose(angles, np.arange(8) * 45.0, atol=1e-9)


def test_the_four_motor_twin_steps_through_the_safety_layer():
    plant = safe_twin(SMALL)
    assert plant.limits.channels == twin_channels(SMALL)
    plant.reset()
    reading = plant.step([4.0, -2.0, 3.0, 1.0])
    assert reading.tendon_tension_n.shape == reading.tendon_displacement_mm.shape == (8,)
    assert reading.position_mm.shape == (6,)
    np.testing.assert_array_equal(reading.command_mm, [4.0, -2.0, 3.0, 1.0])
    # Each motor pulls its pair's first tendon by as much as it releases the second (the
    # encoders lag the command: 25 ms after a step, as far as the motor got).
    moved = reading.tendon_displacement_mm
    np.testing.assert_allclose(moved[[0, 1, 4, 5]], -moved[[3, 2, 7, 6]], atol=1e-12)
    assert plant.hold([4.0, -2.0, 3.0, 1.0], 1.0).tendon_displacement_mm == pytest.approx(
        [4.0, -2.0, 2.0, -4.0, 3.0, 1.0, -1.0, -3.0], abs=0.01
    )
    # A 2-vector is not a command for it: the layer holds the last one and counts it.
    before = plant.interventions["non_finite_held"]
    assert plant.step([1.0, 1.0]).command_mm.tolist() == [4.0, -2.0, 3.0, 1.0]
    assert plant.interventions["non_finite_held"] == before + 1


def test_the_raw_twin_refuses_a_two_vector_naming_its_motors():
    twin = MujocoTwin(SMALL)
    twin.reset()
    with pytest.raises(InvalidCommandError, match=r"shape \(4,\) \(motors A1, B1, A2, B2 in mm\)"):
        twin.step([1.0, 2.0])


def test_readings_are_tip_then_joint_with_noise_on_both():
    twin = MujocoTwin(dataclasses.replace(SMALL, tracker=dataclasses.replace(SILENT, position_noise_mm=0.5)))
    twin.reset()
    errors = []
    for _ in range(200):
        reading = twin.step(np.zeros(4))
        errors.append(reading.position_mm - twin.tracked_position_mm())
    true = twin.tracked_position_mm()
    np.testing.assert_allclose(true[:3], twin.tip_position_mm())
    # (to the MJCF's 6 significant digits of a 33.3 mm segment)
    np.testing.assert_allclose(true[3:], [0.0, 0.0, -1000.0 * SMALL.sections[0].length_m], atol=1e-3)
    # Every coordinate, the joint's too, carries the configured noise (σ within ±20 % at n = 200).
    np.testing.assert_allclose(np.std(errors, axis=0), 0.5, rtol=0.2)


def test_same_seed_gives_bit_identical_readings_and_restore_starts_over():
    commands = np.repeat(np.random.default_rng(0).uniform(-8, 8, (6, 4)), 10, axis=0)

    def run(twin: MujocoTwin) -> list:
        return [twin.reset()] + [twin.step(c) for c in commands]

    first, second = run(MujocoTwin(SMALL)), run(MujocoTwin(SMALL))
    other = run(MujocoTwin(dataclasses.replace(SMALL, seed=1)))
    used = MujocoTwin(SMALL)
    used.reset()
    used.hold((8.0, 8.0, -8.0, 8.0), 600.0)
    used.restore_initial_state(0)
    fresh = MujocoTwin(SMALL)
    fresh.restore_initial_state(0)
    for a, b, c, d in zip(first, second, run(used), run(fresh), strict=True):
        assert a.valid == b.valid and c.valid == d.valid
        for x, y in ((a, b), (c, d)):
            if x.valid:
                assert np.array_equal(x.position_mm, y.position_mm)
            assert np.array_equal(x.tendon_tension_n, y.tendon_tension_n)
        assert np.array_equal(a.tendon_displacement_mm, c.tendon_displacement_mm)  # physics: noise-free
    assert any(
        not np.array_equal(a.tendon_tension_n, o.tendon_tension_n) for a, o in zip(first, other, strict=True)
    )


# --- 3. workspace and analyses -------------------------------------------------------------------
def test_workspace_points_are_the_single_section_grid_and_the_furthest_bends_for_two():
    limit = TwinConfig().tendon_limit_mm
    assert workspace_commands(TwinConfig()) == [
        (a, b) for a in (-limit, 0.0, limit) for b in (-limit, 0.0, limit)
    ]
    points = workspace_commands(EXAMPLE)
    assert len(points) == 1 + 8 + 16 + 8
    assert (limit, 0.0, limit, -limit) in points  # both sections toward +x
    assert (0.0, limit, limit, limit) in points  # both toward +y
    workspace = measure_workspace(SMALL)
    assert workspace["x"][0] == pytest.approx(-workspace["x"][1], abs=0.5)
    assert workspace["z"][0] == pytest.approx(-1000 * SMALL.backbone_length_m, abs=1e-3)


def test_the_fidelity_analyses_and_the_sweep_run_on_four_motors(tmp_path):
    quick = dataclasses.replace(SMALL, reset_tension_s=0.5, reset_settle_s=0.25)  # short resets
    static = ch.static_map(quick, pair=2, n_levels=3)
    assert static.metrics()["pair"] == "A2"
    assert static.metrics()["monotone"]
    # A2 pulls toward (1, 1)/√2: its map reads the tip along that diagonal.
    np.testing.assert_allclose(static.lateral_mm(), static.positions_mm[:, :2].sum(axis=1) / math.sqrt(2))
    assert ch.step_response(quick, duration_s=0.2).positions_mm.shape == (48, 3)
    correlation = ch.cross_correlation(quick, n_samples=60, max_lag=5)
    assert correlation.correlation.shape == (4, 3, 6)
    assert dropout_statistics(quick, n_samples=40).invalid.shape == (40,)
    assert ch.creep_experiment(quick, hold_s=4.0, resets=1).hold_command_mm == (8.0, 0.0, 0.0, 0.0)
    sweep = steady_state_sweep(MujocoTwin(quick), n_per_axis=2, settle_s=0.1, average_s=0.05)
    assert sweep.positions_mm.shape == (16, 6)
    sweep.to_csv(tmp_path / "sweep.csv")
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0]
    assert header == "a1_mm,b1_mm,a2_mm,b2_mm,x_mm,y_mm,z_mm,x_joint_mm,y_joint_mm,z_joint_mm,valid_samples"


# --- 4. the single-section twin is untouched -----------------------------------------------------
SINGLE_SECTION_MJCF_SHA256 = "7b8ee9665d356a4cf46a336bf9a34b675ed94a4c2f367ca2540d7265fc0d4bc0"
"""Of ``build_mjcf(TwinConfig())``: the default twin's model is this document, byte for byte.
It was ``bf89d3fc…`` from before sections existed (8133913) until the hinges moved to the
segment midpoints and the transport delay to 0.185 s (issue 24 item 5)."""


def test_the_single_section_model_is_the_document_it_was():
    assert hashlib.sha256(build_mjcf(TwinConfig()).encode()).hexdigest() == SINGLE_SECTION_MJCF_SHA256
    assert pair_to_tendons(np.array([2.0, -3.0])).tolist() == [2.0, -3.0, 3.0, -2.0]
    assert pair_to_tendons(np.array([1.0, 2.0, 3.0, 4.0])).tolist() == [1, 2, -2, -1, 3, 4, -4, -3]
