"""Build the MJCF of the twin from a :class:`TwinConfig` (a plain XML string).

Structure: a holder (world) with four tendon exits, then a chain of ``n_segments`` tube
segments hanging along -z. Each segment's flexibility is lumped in an x and a y hinge of
stiffness EI/l at its *middle* (a rigid finite-element chain): body ``seg<i>`` runs from the
hinge in segment i to the one in segment i + 1, carrying the lower half of segment i, the
acrylic spacer at its end (four tendon holes at 90°) and the upper half of segment i + 1; the
upper half of segment 1 is fixed to the holder and the last body ends at the tip. Spacers and
holes stay where the spacers are, at the segment ends. With a hinge at each segment's top
instead (a hinge at the holder, none in the last segment), the chain was the rod's
right-endpoint sum: 1.9 % of the x span too far out at 8 mm and its first mode 2.7 % slow
against a converged continuous rod; at the midpoints it is the trapezoidal rule, within
0.05 % statically and 0.4 % of span over a step (``benchmarks/continuous_rod.py``).
Four spatial tendons run from the holder through the holes to the tip, each pulled by a
pull-only position actuator ("drive") with a motor lag (``timeconst``) and a transport
``delay``; four force-free actuators with the same dynamics ("encoder") hold the motor
positions the encoders read.

With sections (:mod:`tdcr.plant.sections`) each section adds four tendons that end at its
last spacer: a spacer has a hole for every tendon that passes it (eight in the proximal
section of a two-section twin), each hinge carries its own segment's stiffness and damping,
and a site ``section<k>_end`` marks each joint between sections (where a joint sensor
reads). The single-section document has no per-hinge attributes (the defaults carry them).
"""

from __future__ import annotations

import math

from tdcr.plant.config import TwinConfig
from tdcr.plant.sections import Section, TendonRoute, resolve_sections, tendon_routes


def _hole_sites(prefix: str, routes: tuple[TendonRoute, ...], offset_m: float, z_m: float) -> list[str]:
    return [
        f'<site name="{prefix}_{route.name}" pos="{route.direction[0] * offset_m:.6g} '
        f'{route.direction[1] * offset_m:.6g} {z_m:.6g}"/>'
        for route in routes
    ]


def _tube_mass(config: TwinConfig, section: Section, length_m: float) -> float:
    """Mass of ``length_m`` of ``section``'s tube (kg)."""
    area = math.pi / 4 * (section.outer_diameter_m**2 - section.inner_diameter_m**2)
    return config.backbone_density_kg_m3 * area * length_m


def _joint_attributes(config: TwinConfig, section: Section | None) -> str:
    """Stiffness (elastic + creep spring) and damping of a hinge; ``None``: the default's."""
    if section is None:
        return ""
    stiffness = section.joint_stiffness_nm_rad * (1 + config.creep_stiffness_ratio)
    damping = config.damping_time_s * section.joint_stiffness_nm_rad
    return f' stiffness="{stiffness:.6g}" damping="{damping:.6g}"'


def _tube_geom(name: str, section: Section, mass_kg: float, top_m: float, bottom_m: float) -> str:
    return (
        f'<geom name="{name}" type="capsule" fromto="0 0 {top_m:.6g} 0 0 {bottom_m:.6g}" '
        f'size="{section.outer_diameter_m / 2:.6g}" mass="{mass_kg:.6g}" rgba="0.9 0.9 0.85 1"/>'
    )


def _segment_body(config: TwinConfig, sections: tuple[Section, ...], index: int, inner: str) -> str:
    """Body ``seg<index>``: from the hinge at the middle of segment ``index`` to the hinge at the
    middle of the next, carrying the lower half of its segment, the spacer at its end (holes,
    section-end site) and the upper half of the next segment (the tip sphere on the last)."""
    section = _section_of(sections, index)
    following = _section_of(sections, index + 1) if index < config.n_segments else None
    multi = len(sections) > 1
    joint = _joint_attributes(config, section if multi else None)
    half = section.segment_length_m / 2
    spacer_mass = (
        config.spacer_density_kg_m3 * math.pi * config.spacer_radius_m**2 * config.spacer_thickness_m
    )
    above = (
        section.segment_length_m / 2 if index == 1 else _section_of(sections, index - 1).segment_length_m / 2
    )
    routes = tuple(route for route in tendon_routes(config) if route.last_segment >= index)
    lines = [
        f'<body name="seg{index}" pos="0 0 {-(above + half if index > 1 else half):.6g}">',
        f'<joint name="seg{index}_x" axis="1 0 0"{joint}/>',
        f'<joint name="seg{index}_y" axis="0 1 0"{joint}/>',
        _tube_geom(f"tube{index}", section, _tube_mass(config, section, half), 0.0, -half),
        f'<geom name="spacer{index}" type="cylinder" pos="0 0 {-half:.6g}" '
        f'size="{config.spacer_radius_m:.6g} {config.spacer_thickness_m / 2:.6g}" '
        f'mass="{spacer_mass:.6g}" rgba="0.6 0.8 1 0.6"/>',
        *_hole_sites(f"hole{index}", routes, config.tendon_offset_m, -half),
    ]
    if following is not None:
        below = following.segment_length_m / 2
        mass = _tube_mass(config, following, below)
        lines.append(_tube_geom(f"tube{index + 1}_top", following, mass, -half, -half - below))
    if multi and index == section.last_segment and section is not sections[-1]:
        lines.append(f'<site name="section{section.number}_end" pos="0 0 {-half:.6g}" size="0.002"/>')
    if following is None:
        lines += [
            f'<geom name="tip" type="sphere" pos="0 0 {-half:.6g}" size="0.004" '
            f'mass="{config.tip_mass_kg:.6g}" contype="1" rgba="1 0.3 0.2 1"/>',
            f'<site name="tip" pos="0 0 {-half:.6g}" size="0.002"/>',
        ]
    lines.append(inner)
    lines.append("</body>")
    return "\n".join(lines)


def _section_of(sections: tuple[Section, ...], index: int) -> Section:
    return next(s for s in sections if s.first_segment <= index <= s.last_segment)


def _tendons(config: TwinConfig) -> str:
    parts = []
    for route in tendon_routes(config):
        sites = [f'<site site="holder_{route.name}"/>'] + [
            f'<site site="hole{i}_{route.name}"/>' for i in range(1, route.last_segment + 1)
        ]
        parts.append(f'<spatial name="{route.name}" width="0.0005">' + "".join(sites) + "</spatial>")
    return "\n".join(parts)


def _actuators(config: TwinConfig) -> str:
    names = [route.name for route in tendon_routes(config)]
    history = math.ceil(config.transport_delay_s / config.physics_timestep_s) + 2
    # Linear interpolation of the delayed command: a delay between two physics steps acts as
    # that (a calibration searches it continuously); on a whole number of steps it is exact.
    delay = (
        f'delay="{config.transport_delay_s:.6g}" nsample="{history}" interp="linear" '
        if config.transport_delay_s > 0
        else ""
    )
    dynamics = f'timeconst="{config.motor_timeconst_s:.6g}" {delay}'
    drives = [
        f'<position name="drive_{name}" tendon="{name}" kp="{config.tendon_stiffness_n_m:.6g}" '
        f'kv="{config.tendon_damping_n_s_m:.6g}" {dynamics}'
        f'forcerange="{-config.tendon_force_max_n:.6g} 0"/>'
        for name in names
    ]
    # Force-free replicas with the same delay and lag: their state is the motor position
    # the encoders measure, before the friction play of the tendon path.
    encoders = [
        f'<general name="encoder_{name}" tendon="{name}" dyntype="filterexact" '
        f'dynprm="{config.motor_timeconst_s:.6g}" gainprm="0" biasprm="0 0 0" {delay}/>'
        for name in names
    ]
    return "\n".join(drives + encoders)


def _wall(config: TwinConfig) -> str:
    if config.wall_x_m is None:
        return ""
    # A plane's normal is its local z; rotate it to face -x (toward the robot).
    return (
        f'<geom name="wall" type="plane" pos="{config.wall_x_m:.6g} 0 -0.1" size="0.2 0.2 0.01" '
        f'zaxis="-1 0 0" contype="0" conaffinity="1" rgba="0.5 0.5 0.5 0.3"/>'
    )


def build_mjcf(config: TwinConfig) -> str:
    """The complete MJCF document of the twin for ``config``.

    Solver choices (CG, dense Jacobian, contacts off unless a wall exists) were measured
    fastest on 2 cores with no change of the tip trajectory above 1e-4 mm.
    """
    stiffness = config.joint_stiffness_nm_rad * (1 + config.creep_stiffness_ratio)
    damping = config.damping_time_s * config.joint_stiffness_nm_rad
    sections = resolve_sections(config)
    body = ""
    for index in range(config.n_segments, 0, -1):
        body = _segment_body(config, sections, index, body)
    first = sections[0]
    half = first.segment_length_m / 2  # the upper half of segment 1, fixed to the holder
    return f"""<mujoco model="tdcr_twin">
<compiler angle="radian" autolimits="true"/>
<option timestep="{config.physics_timestep_s:.6g}" integrator="implicitfast"
        solver="CG" jacobian="dense" gravity="0 0 {-config.gravity_m_s2:.6g}">
  <flag contact="{"enable" if config.wall_x_m is not None else "disable"}"/>
</option>
<default>
  <joint type="hinge" stiffness="{stiffness:.6g}" damping="{damping:.6g}"/>
  <geom contype="0" conaffinity="0"/>
  <site size="0.0008"/>
</default>
<worldbody>
<light pos="0 0 0.3" dir="0 0 -1"/>
<body name="holder" pos="0 0 0">
<geom name="holder" type="cylinder" size="0.012 0.005" pos="0 0 0.005" rgba="0.3 0.3 0.3 1"/>
{chr(10).join(_hole_sites("holder", tendon_routes(config), config.tendon_offset_m, 0.0))}
{_tube_geom("tube1_top", first, _tube_mass(config, first, half), 0.0, -half)}
</body>
{body}
{_wall(config)}
</worldbody>
<tendon>
{_tendons(config)}
</tendon>
<actuator>
{_actuators(config)}
</actuator>
</mujoco>
"""
