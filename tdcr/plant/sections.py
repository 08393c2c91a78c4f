"""The geometry a :class:`TwinConfig`'s sections imply: segments, tendon routes, channels.

A twin's backbone is one or more *sections* from the holder to the tip
(:attr:`TwinConfig.sections`; none given: the thesis's single section). Each section is a
chain of rigid segments and ends in a spacer where its own four tendons are knotted: two
antagonistic pairs, A/D and B/C, each driven by one motor. A tendon runs straight through
the spacer holes of every segment from the holder to its section's end, so it bends every
section it passes (the distal tendons load the proximal section).

Names: the single-section twin keeps the thesis's (motors A, B; tendons A-D; outputs x, y,
z of the tip sensor). With sections, every name carries the section's number from the
holder: motors ``A1, B1, A2, B2``, tendons ``A1, B1, C1, D1, A2, ...``; a joint sensor
(:attr:`TwinConfig.joint_sensor`) adds ``x_joint, y_joint, z_joint`` (``x_joint1``, ... when
there are several joints).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from tdcr.plant.config import TwinConfig, tube_bending_stiffness
from tdcr.plant.interface import TENDON_NAMES, Channel, Channels, endoscope_channels

HOLE_ANGLES_DEG = {"A": 0.0, "B": 90.0, "C": -90.0, "D": 180.0}
"""Angle of each tendon's hole from its section's tendon angle (deg): A/D and B/C are pairs."""


def _unit(angle_rad: float) -> tuple[float, float]:
    """(cos, sin) with the rounding noise of multiples of 90° removed (exact 0 and ±1)."""
    return tuple(0.0 if abs(v) < 1e-12 else float(v) for v in (math.cos(angle_rad), math.sin(angle_rad)))


@dataclass(frozen=True)
class Section:
    """One section of a twin, resolved: its segments, tube and tendons."""

    number: int
    """1 for the proximal section (at the holder), counting toward the tip."""
    suffix: str
    """What the section's names carry: ``""`` for a single-section twin, else its number."""
    length_m: float
    n_segments: int
    first_segment: int
    """Index of its first segment in the whole chain (1 = the one at the holder)."""
    tendon_angle_rad: float
    outer_diameter_m: float
    inner_diameter_m: float
    youngs_modulus_pa: float

    @property
    def last_segment(self) -> int:
        """Index of its last segment: its tendons end at this segment's spacer."""
        return self.first_segment + self.n_segments - 1

    @property
    def segment_length_m(self) -> float:
        return self.length_m / self.n_segments

    @property
    def bending_stiffness_nm2(self) -> float:
        """Flexural rigidity EI of the section's tube (N·m²)."""
        return tube_bending_stiffness(self.outer_diameter_m, self.inner_diameter_m, self.youngs_modulus_pa)

    @property
    def joint_stiffness_nm_rad(self) -> float:
        """Elastic stiffness of each of its hinges, EI / segment length (N·m/rad)."""
        return self.bending_stiffness_nm2 / self.segment_length_m

    @property
    def tendons(self) -> tuple[str, ...]:
        return tuple(f"{letter}{self.suffix}" for letter in TENDON_NAMES)

    @property
    def motors(self) -> tuple[str, str]:
        """Its motors: the first drives pair A/D (pulls A), the second B/C (pulls B)."""
        return (f"A{self.suffix}", f"B{self.suffix}")

    def hole_direction(self, letter: str) -> tuple[float, float]:
        """Unit vector in the cross-section (x, y) from the axis to tendon ``letter``'s hole."""
        return _unit(self.tendon_angle_rad + math.radians(HOLE_ANGLES_DEG[letter]))


def resolve_sections(config: TwinConfig) -> tuple[Section, ...]:
    """The sections of ``config``, from the holder to the tip; without :attr:`TwinConfig.sections`
    one section of the whole backbone with the twin's tube and tendons at 0°."""
    if not config.sections:
        return (
            Section(
                number=1,
                suffix="",
                length_m=config.backbone_length_m,
                n_segments=config.n_segments,
                first_segment=1,
                tendon_angle_rad=0.0,
                outer_diameter_m=config.outer_diameter_m,
                inner_diameter_m=config.inner_diameter_m,
                youngs_modulus_pa=config.youngs_modulus_pa,
            ),
        )
    resolved, first = [], 1
    for number, section in enumerate(config.sections, start=1):
        resolved.append(
            Section(
                number=number,
                suffix=str(number),
                length_m=section.length_m,
                n_segments=section.n_segments,
                first_segment=first,
                tendon_angle_rad=math.radians(section.tendon_angle_deg),
                outer_diameter_m=_or(section.outer_diameter_m, config.outer_diameter_m),
                inner_diameter_m=_or(section.inner_diameter_m, config.inner_diameter_m),
                youngs_modulus_pa=_or(section.youngs_modulus_pa, config.youngs_modulus_pa),
            )
        )
        first += section.n_segments
    return tuple(resolved)


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


@dataclass(frozen=True)
class TendonRoute:
    """One tendon: its name, hole direction and the segment whose spacer it is knotted to."""

    name: str
    direction: tuple[float, float]
    """Unit vector from the backbone axis to its holes, in every spacer's frame."""
    last_segment: int


def tendon_routes(config: TwinConfig) -> tuple[TendonRoute, ...]:
    """Every tendon of ``config`` in the order of a reading's arrays (section by section, A-D)."""
    return tuple(
        TendonRoute(name, section.hole_direction(letter), section.last_segment)
        for section in resolve_sections(config)
        for letter, name in zip(TENDON_NAMES, section.tendons, strict=True)
    )


def sensor_sites(config: TwinConfig) -> tuple[str, ...]:
    """The MJCF sites the tracker reads, in output order: the tip, then each section joint
    when :attr:`TwinConfig.joint_sensor` is set."""
    joints = [f"section{s.number}_end" for s in resolve_sections(config)[:-1]] if config.joint_sensor else []
    return ("tip", *joints)


def twin_channels(config: TwinConfig) -> Channels:
    """The motors, tendons and tracked coordinates of a twin of ``config``, without building
    it: the thesis's :func:`endoscope_channels` for a single section, else the names of the
    module docstring."""
    sections = resolve_sections(config)
    if len(sections) == 1:
        return endoscope_channels()
    joints = len(sections) - 1 if config.joint_sensor else 0
    sensors = ["tip"] + ["joint" if joints == 1 else f"joint{k}" for k in range(1, joints + 1)]
    return Channels(
        commands=tuple(Channel(name, "mm") for section in sections for name in section.motors),
        tendons=tuple(name for section in sections for name in section.tendons),
        outputs=tuple(
            Channel(axis if sensor == "tip" else f"{axis}_{sensor}", "mm", sensor)
            for sensor in sensors
            for axis in "xyz"
        ),
    )


def pull_directions(config: TwinConfig) -> np.ndarray:
    """Shape (motors, 2): for each motor, the unit vector (x, y) of the tendon it pulls at a
    positive command, the direction it bends its section toward (A: +x, B: +y at 0°)."""
    return np.array(
        [section.hole_direction(letter) for section in resolve_sections(config) for letter in "AB"]
    )


def pair_to_tendons(command_mm: np.ndarray) -> np.ndarray:
    """Displacements of A, B, C, D (mm) for a pair command (A, B): D = -A, C = -B; with one
    (A, B) pair per section (``A1, B1, A2, B2``), the displacements of each section's four
    tendons in turn (``A1, B1, C1, D1, A2, ...``)."""
    if len(command_mm) == 2:
        a, b = command_mm
        return np.array([a, b, -b, -a])
    pairs = np.asarray(command_mm, dtype=float).reshape(-1, 2)
    return np.column_stack([pairs[:, 0], pairs[:, 1], -pairs[:, 1], -pairs[:, 0]]).ravel()


def workspace_commands(config: TwinConfig) -> list[tuple[float, ...]]:
    """The commands whose settled tips bound the workspace, in the order of the grid
    {-L, 0, L}^m (m motors): zero, each motor alone at ±L, every corner {-L, L}^m, and for
    each of the 8 compass directions the command that bends every section toward it (each
    motor at ±L where its pulled tendon leans toward the direction, 0 where it is square to
    it). For one section (m = 2) that is the whole 3×3 grid; for two sections (m = 4) 33 of
    the 81 points."""
    limit = config.tendon_limit_mm
    directions = pull_directions(config)
    width = len(directions)
    wanted = {tuple(0.0 for _ in range(width))}
    wanted |= {tuple(limit * s * (i == k) for i in range(width)) for k in range(width) for s in (-1, 1)}
    wanted |= set(itertools.product((-limit, limit), repeat=width))
    for angle in np.arange(8) * math.pi / 4:
        leaning = directions @ np.array([math.cos(angle), math.sin(angle)])
        wanted.add(tuple(limit * float(np.sign(v)) if abs(v) > 1e-9 else 0.0 for v in leaning))
    return [c for c in itertools.product((-limit, 0.0, limit), repeat=width) if c in wanted]
