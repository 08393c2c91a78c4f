"""The twin against a converged continuous rod: the tendon step responses and the first mode.

The reference is the same rod as a single-section twin (tube EI, tube mass per length, the
spacer disks where the twin has them, the tip mass, the hinge damping of ``damping_time_s``,
the same tendons, motors and gravity), built here independently of ``tdcr.plant.mjcf``: a
chain of ``--elements`` rigid elements (a multiple of the twin's segments) with the rod's
compliance lumped at a hinge per element. Bodies get exact inertias (tube piece as a thin
tube, spacer disks, tip sphere); the tendons pass only the holes of the real spacers.
Friction, creep, transport delay and tracker noise are off (the twin's are switched off
too), and the positions are read at the time they belong to (kinematics after the step).

It prints, for tendon steps of 2, 4 and 8 mm from the straight rest: the settled tip x of
the twin and of the reference, their difference in % of the twin's x span at ±8 mm, the
first-mode frequency of each (the spectral peak of the 8 mm response's ringing), and the
largest difference of the tip-x responses over 0–3 s in % of span, with the time at which
it occurs. ``--placement top`` builds the reference with the hinge at each element's top (the
layout of the twin before hinges moved to element midpoints), to show both converge.

    python benchmarks/continuous_rod.py [--elements 160] [--placement mid] [--timestep 0.00125]
        [--steps 2 4 8] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import mujoco
import numpy as np

from tdcr.plant import MujocoTwin, TrackerConfig, TwinConfig, measure_workspace

SILENT = TrackerConfig(
    position_noise_mm=0.0, dropout_max_probability=0.0, dropout_edge_probability=0.0, tension_noise_n=0.0
)
QUIET = dataclasses.replace(
    TwinConfig(), tendon_friction_n=0.0, creep_stiffness_ratio=0.0, transport_delay_s=0.0, tracker=SILENT
)
"""The default twin with friction, creep, transport delay and tracker noise off."""
STEPS_MM = (2.0, 4.0, 8.0)
DURATION_S = 3.0
SETTLE_S = 6.0
"""Time after the step at which the settled position is read (the ringing has died out)."""
TENDONS = {"A": (1.0, 0.0), "B": (0.0, 1.0), "C": (0.0, -1.0), "D": (-1.0, 0.0)}


@dataclasses.dataclass(frozen=True)
class Body:
    """One rigid body of the chain: where its hinge sits along the rod and what it carries."""

    hinge_s: float
    """Arc length of its hinge from the holder (m)."""
    end_s: float
    """Arc length of its distal end (m)."""
    stiffness: float
    """Its hinge's stiffness (N·m/rad): EI over the rod length the hinge stands for."""


def chain(config: TwinConfig, n_elements: int, placement: str) -> list[Body]:
    """The bodies of a chain of ``n_elements`` equal elements: ``mid`` puts each element's
    hinge at its midpoint (a rigid half element at the holder and at the tip), ``top`` at its
    top end (the first hinge at the holder)."""
    length = config.backbone_length_m
    h = length / n_elements
    stiffness = config.bending_stiffness_nm2 / h
    if placement == "mid":
        return [Body((j + 0.5) * h, min((j + 1.5) * h, length), stiffness) for j in range(n_elements)]
    if placement == "top":
        return [Body(j * h, (j + 1) * h, stiffness) for j in range(n_elements)]
    raise ValueError(f"placement must be 'mid' or 'top'. Got {placement!r}")


def _inertial(config: TwinConfig, body: Body, spacers_s: list[float], tip: bool) -> str:
    """``<inertial>`` of a body (frame at its hinge, z along the rod): tube piece, spacers, tip."""
    outer, inner = config.outer_diameter_m / 2, config.inner_diameter_m / 2
    density = config.backbone_density_kg_m3 * math.pi * (outer**2 - inner**2)
    disk_r, disk_t = config.spacer_radius_m, config.spacer_thickness_m
    disk_m = config.spacer_density_kg_m3 * math.pi * disk_r**2 * disk_t
    # (mass, centre z below the hinge, transverse inertia about own centre, axial inertia)
    length = body.end_s - body.hinge_s
    tube_m = density * length
    parts = [
        (
            tube_m,
            length / 2,
            tube_m * (length**2 / 12 + (outer**2 + inner**2) / 4),
            tube_m * (outer**2 + inner**2) / 2,
        )
    ]
    parts += [
        (disk_m, s - body.hinge_s, disk_m * (3 * disk_r**2 + disk_t**2) / 12, disk_m * disk_r**2 / 2)
        for s in spacers_s
    ]
    if tip:
        tip_i = 0.4 * config.tip_mass_kg * 0.004**2
        parts.append((config.tip_mass_kg, length, tip_i, tip_i))
    mass = sum(p[0] for p in parts)
    centre = sum(p[0] * p[1] for p in parts) / mass
    transverse = sum(p[2] + p[0] * (p[1] - centre) ** 2 for p in parts)
    axial = sum(p[3] for p in parts)
    return (
        f'<inertial pos="0 0 {-centre:.9g}" mass="{mass:.9g}" '
        f'diaginertia="{transverse:.9g} {transverse:.9g} {axial:.9g}"/>'
    )


def rod_mjcf(
    config: TwinConfig, n_elements: int, placement: str = "mid", timestep_s: float | None = None
) -> str:
    """MJCF of the reference rod for a single-section ``config`` (spacers at the ends of the
    twin's ``n_segments`` segments; ``n_elements`` a multiple of them)."""
    if (
        config.sections
        or config.tendon_friction_n
        or config.creep_stiffness_ratio
        or config.transport_delay_s
    ):
        raise ValueError("the reference rod is single-section, without friction, creep or transport delay")
    per_spacer, rest = divmod(n_elements, config.n_segments)
    if rest or per_spacer < 1:
        raise ValueError(f"n_elements must be a multiple of n_segments={config.n_segments}. Got {n_elements}")
    bodies = chain(config, n_elements, placement)
    spacers = [config.backbone_length_m * i / config.n_segments for i in range(1, config.n_segments + 1)]
    eps = 1e-12
    inner = ""
    # a spacer on a hinge belongs to the body above it (as in the twin with hinges at the tops)
    xml_bodies = [
        (body, [s for s in spacers if body.hinge_s + eps < s <= body.end_s + eps]) for body in bodies
    ]
    for index in range(len(xml_bodies) - 1, -1, -1):
        body, mine = xml_bodies[index]
        parent_s = xml_bodies[index - 1][0].hinge_s if index else 0.0
        damping = config.damping_time_s * body.stiffness
        holes = "".join(
            f'<site name="hole{index}_{name}_{k}" pos="{d[0] * config.tendon_offset_m:.9g} '
            f'{d[1] * config.tendon_offset_m:.9g} {-(s - body.hinge_s):.9g}"/>'
            for k, s in enumerate(mine)
            for name, d in TENDONS.items()
        )
        tip = index == len(bodies) - 1
        tip_site = f'<site name="tip" pos="0 0 {-(body.end_s - body.hinge_s):.9g}"/>' if tip else ""
        inner = (
            f'<body name="b{index}" pos="0 0 {-(body.hinge_s - parent_s):.9g}">'
            + "".join(
                f'<joint name="j{index}_{axis}" axis="{vector}" stiffness="{body.stiffness:.9g}" '
                f'damping="{damping:.9g}"/>'
                for axis, vector in (("x", "1 0 0"), ("y", "0 1 0"))
            )
            + f"{_inertial(config, body, mine, tip)}{holes}{tip_site}{inner}</body>\n"
        )
    holder = "".join(
        f'<site name="holder_{name}" pos="{d[0] * config.tendon_offset_m:.9g} '
        f'{d[1] * config.tendon_offset_m:.9g} 0"/>'
        for name, d in TENDONS.items()
    )
    site_names = [
        f"hole{index}_{{name}}_{k}" for index, (_, mine) in enumerate(xml_bodies) for k in range(len(mine))
    ]
    tendons = "".join(
        f'<spatial name="{name}"><site site="holder_{name}"/>'
        + "".join(f'<site site="{n.format(name=name)}"/>' for n in site_names)
        + "</spatial>"
        for name in TENDONS
    )
    actuators = "".join(
        f'<position name="drive_{name}" tendon="{name}" kp="{config.tendon_stiffness_n_m:.9g}" '
        f'kv="{config.tendon_damping_n_s_m:.9g}" timeconst="{config.motor_timeconst_s:.9g}" '
        f'forcerange="{-config.tendon_force_max_n:.9g} 0"/>'
        for name in TENDONS
    )
    dt = timestep_s or config.physics_timestep_s
    return f"""<mujoco model="reference_rod">
<option timestep="{dt:.9g}" integrator="implicitfast" gravity="0 0 {-config.gravity_m_s2:.9g}">
<flag contact="disable"/></option>
<worldbody>{holder}{inner}</worldbody>
<tendon>{tendons}</tendon>
<actuator>{actuators}</actuator>
</mujoco>"""


def rod_step_response(
    config: TwinConfig,
    step_mm: float,
    n_elements: int,
    placement: str = "mid",
    timestep_s: float | None = None,
    duration_s: float = DURATION_S,
) -> np.ndarray:
    """Tip x (mm) of the reference rod at every control period after a step of tendon pair A/D
    by ``step_mm`` from the straight rest at the pretension (sample k at (k + 1)/rate s)."""
    model = mujoco.MjModel.from_xml_string(rod_mjcf(config, n_elements, placement, timestep_s))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    zero = data.ten_length.copy() - config.pretension_n / config.tendon_stiffness_n_m
    data.act[:] = zero
    data.ctrl[:] = zero + np.array([-step_mm, 0.0, 0.0, step_mm]) / 1000.0
    substeps = round(1 / (config.control_rate_hz * model.opt.timestep))
    tip = model.site("tip").id
    positions = []
    for _ in range(round(duration_s * config.control_rate_hz)):
        mujoco.mj_step(model, data, nstep=substeps)
        mujoco.mj_kinematics(model, data)
        positions.append(1000.0 * data.site_xpos[tip, 0])
    return np.array(positions)


def twin_step_response(config: TwinConfig, step_mm: float, duration_s: float = DURATION_S) -> np.ndarray:
    """Tip x (mm) of the twin after a reset and a step of pair A/D, sample k at (k + 1)/rate s
    after the step, as the twin's readings report it (``position_mm``, noise off)."""
    twin = MujocoTwin(config)
    twin.reset()
    return np.array(
        [twin.step((step_mm, 0.0)).position_mm[0] for _ in range(round(duration_s * config.control_rate_hz))]
    )


def first_mode_hz(x_mm: np.ndarray, rate_hz: float) -> float:
    """Frequency of the largest spectral peak of the ringing about the settled value (Hz),
    refined by a parabola through the peak bin and its neighbours (zero-padded FFT)."""
    ringing = x_mm - x_mm[-20:].mean()
    ringing = ringing[round(0.3 * rate_hz) :]  # past the motor lag's rise
    n = 64 * len(ringing)
    spectrum = np.abs(np.fft.rfft(ringing * np.hanning(len(ringing)), n))
    k = int(np.argmax(spectrum[1:])) + 1
    a, b, c = spectrum[k - 1 : k + 2]
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) * rate_hz / n


def compare(
    config: TwinConfig,
    n_elements: int,
    placement: str,
    timestep_s: float | None = None,
    steps_mm: tuple[float, ...] = STEPS_MM,
) -> dict:
    """The figures of the module docstring for ``config`` against its reference rod."""
    span = float(np.subtract(*measure_workspace(config)["x"][::-1]))
    rows = {}
    for step in steps_mm:
        twin = twin_step_response(config, step, SETTLE_S)
        rod = rod_step_response(config, step, n_elements, placement, timestep_s, SETTLE_S)
        window = round(DURATION_S * config.control_rate_hz)
        gap = np.abs(twin[:window] - rod[:window])
        worst = int(np.argmax(gap))
        rows[f"{step:g} mm"] = {
            "settled_twin_mm": float(twin[-20:].mean()),
            "settled_rod_mm": float(rod[-20:].mean()),
            "settled_diff_percent_span": 100 * float(twin[-20:].mean() - rod[-20:].mean()) / span,
            "first_mode_twin_hz": first_mode_hz(twin, config.control_rate_hz),
            "first_mode_rod_hz": first_mode_hz(rod, config.control_rate_hz),
            "max_diff_percent_span": 100 * float(gap[worst]) / span,
            "max_diff_at_s": (worst + 1) / config.control_rate_hz,
        }
    return {"x_span_mm": span, "elements": n_elements, "placement": placement, "steps": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elements", type=int, default=160, help="reference elements (multiple of 20)")
    parser.add_argument(
        "--placement", choices=("mid", "top"), default="mid", help="reference hinge placement"
    )
    parser.add_argument(
        "--timestep", type=float, default=0.00125, help="reference physics timestep (s; the twin's: 0.0025)"
    )
    parser.add_argument("--steps", type=float, nargs="+", default=list(STEPS_MM), help="tendon steps (mm)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    started = time.perf_counter()
    result = compare(QUIET, args.elements, args.placement, args.timestep, tuple(args.steps))
    result["wall_s"] = time.perf_counter() - started
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"reference: {args.elements} elements, hinges at element {args.placement}s; "
        f"x span {result['x_span_mm']:.1f} mm"
    )
    print(
        f"{'step':>6}{'twin x':>9}{'rod x':>9}{'diff %':>8}{'twin Hz':>9}{'rod Hz':>8}{'max %':>7}{'at s':>6}"
    )
    for name, row in result["steps"].items():
        print(
            f"{name:>6}{row['settled_twin_mm']:>9.2f}{row['settled_rod_mm']:>9.2f}"
            f"{row['settled_diff_percent_span']:>8.2f}{row['first_mode_twin_hz']:>9.3f}"
            f"{row['first_mode_rod_hz']:>8.3f}{row['max_diff_percent_span']:>7.2f}{row['max_diff_at_s']:>6.3f}"
        )
    print(f"wall time {result['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
