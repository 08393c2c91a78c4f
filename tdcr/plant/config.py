"""Typed parameters of the MuJoCo twin, with units and documented defaults.

Every physical number of the twin lives in :class:`TwinConfig`. Field names carry their
unit (``_m``, ``_s``, ``_n``, ``_mm``...). The defaults reproduce the behaviour of the
thesis's bench (``../shared/SPEC.md`` §1): ±8 mm moves the tip about ±68 mm laterally, the
tendon→tip cross-correlation peaks near 11 samples, steps ring, tendon stiction traces a
hysteresis loop and the backbone creeps with a time constant of minutes.

The thesis gives no backbone length; we chose 0.2 m (20 segments of 10 mm).

The backbone is one section by default (the thesis's endoscope). :attr:`TwinConfig.sections`
describes a multi-section twin instead (:class:`SectionConfig`; the geometry it implies is
:mod:`tdcr.plant.sections`). "Segment" keeps its meaning: a rigid link of the discretisation.

Long module: every physical number of the twin, its unit, default and validation, in one
place (the twin's single source of parameters, and what a config file holds).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from tdcr.errors import TdcrError, check_field_types, refuse_unknown_keys
from tdcr.plant.events import TwinEvent, events_from

TRACKER_RATE_HZ = 40.0
"""The thesis's tracker rate (Hz): one tip reading every 25 ms, and one control step per
reading. The default control rate of the twin, the bench and the backends; code without a
plant at hand (a model rollout's speeds, plot time axes) uses it too."""


class ConfigError(TdcrError):
    """A configuration value or key is invalid; the message names it and says what to do."""


def tube_bending_stiffness(
    outer_diameter_m: float, inner_diameter_m: float, youngs_modulus_pa: float
) -> float:
    """Flexural rigidity EI (N·m²) of a tube: E · π/64 · (OD⁴ − ID⁴)."""
    second_moment = math.pi / 64 * (outer_diameter_m**4 - inner_diameter_m**4)
    return youngs_modulus_pa * second_moment


@dataclass(frozen=True)
class TrackerConfig:
    """The electromagnetic tracker (NDI Aurora-like) and the tension load cells.

    A reading is invalid with probability
    ``p = p_max / (1 + exp(-(a - a_half) / a_width)) + p_edge * (r / r_edge)^4`` (clipped to
    1), where ``a`` is the tip acceleration over the last sample interval and ``r`` the
    lateral distance of the tip from the rest axis: invalid readings come with violent
    motion and, more rarely, at the workspace edge (thesis fig. 4.3).
    """

    position_noise_mm: float = 0.1
    """Standard deviation of white Gaussian noise on each tracked coordinate (mm)."""
    dropout_max_probability: float = 0.6
    """Asymptotic invalid-reading probability at very high tip acceleration (0..1)."""
    dropout_half_accel_m_s2: float = 26.0
    """Tip acceleration at which the acceleration term reaches half its maximum (m/s²)."""
    dropout_accel_width_m_s2: float = 3.0
    """Width of the logistic rise of the dropout probability with acceleration (m/s²)."""
    dropout_edge_probability: float = 0.01
    """Extra invalid-reading probability at lateral distance ``dropout_edge_radius_mm``."""
    dropout_edge_radius_mm: float = 68.0
    """Lateral tip distance at which the edge term equals ``dropout_edge_probability`` (mm)."""
    tension_noise_n: float = 0.01
    """Standard deviation of load-cell noise on each tendon tension (N)."""


@dataclass(frozen=True)
class SectionConfig:
    """One section of the backbone: a stretch whose own two antagonistic tendon pairs end at
    its distal spacer. Sections are listed from the holder (proximal) to the tip.

    A section's tendons run straight, parallel to the backbone, through the spacer holes of
    every section before it: their tension bends those sections too (the distal tendons
    load the proximal section). Its holes sit at ``TwinConfig.tendon_offset_m`` from the axis,
    A at ``tendon_angle_deg`` from +x (toward +y), B at +90°, C at -90° and D at 180° from A;
    each of its two motors drives one pair (A/D, B/C) as in the single-section twin. Tube
    fields left ``None`` take the twin's (``outer_diameter_m``, ...).
    """

    length_m: float
    """Length of the section along the backbone (m)."""
    n_segments: int
    """Rigid segments of the section, each joined to its parent by an x and a y hinge."""
    tendon_angle_deg: float = 0.0
    """Angle of the section's tendon A about the backbone axis, from +x toward +y (deg).
    Sections need different angles modulo 90° so their holes in a shared spacer do not
    coincide (two sections: 0° and 45°, the eight holes evenly spaced)."""
    outer_diameter_m: float | None = None
    """Outer diameter of the section's tube (m); ``None``: the twin's ``outer_diameter_m``."""
    inner_diameter_m: float | None = None
    """Inner diameter of the section's tube (m); ``None``: the twin's ``inner_diameter_m``."""
    youngs_modulus_pa: float | None = None
    """Young's modulus of the section's tube (Pa); ``None``: the twin's ``youngs_modulus_pa``."""


@dataclass(frozen=True)
class TwinConfig:
    """Physical and numerical parameters of the tendon-driven continuum robot twin.

    Geometry: the backbone hangs from its base along -z (gravity -z), tendon A at +x,
    B at +y, C at -y, D at -x. Pulling A bends the tip toward +x, pulling B toward +y.
    """

    seed: int = 0
    """Seed of the tracker/load-cell noise generator (same seed: bit-identical readings)."""

    # --- backbone -----------------------------------------------------------------------
    n_segments: int = 20
    """Rigid segments the backbone is split into; each joins its parent by an x and a y hinge."""
    backbone_length_m: float = 0.2
    """Free length of the backbone from holder to tip (m). The thesis gives none."""
    outer_diameter_m: float = 0.006
    """Outer diameter of the polyurethane tube (m), thesis §3.2.1."""
    inner_diameter_m: float = 0.004
    """Inner diameter of the tube (m); the tracker cable runs inside."""
    youngs_modulus_pa: float = 30e6
    """Young's modulus of the tube (Pa); EI ≈ 1.5e-3 N·m² with the default diameters."""
    backbone_density_kg_m3: float = 1200.0
    """Density of polyurethane (kg/m³)."""
    damping_time_s: float = 0.025
    """Joint damping divided by joint stiffness (s); sets how much a step rings."""
    spacer_radius_m: float = 0.008
    """Radius of the acrylic spacer disks (m)."""
    spacer_thickness_m: float = 0.002
    """Thickness of the spacer disks (m), thesis §3.2.1."""
    spacer_density_kg_m3: float = 1190.0
    """Density of acrylic (kg/m³)."""
    tip_mass_kg: float = 0.002
    """Mass of the tip connector and the 6D probe (kg)."""
    sections: tuple[SectionConfig, ...] = ()
    """The backbone's sections from holder to tip (:class:`SectionConfig`). ``()``, the
    default and what every file without the key means: one section of ``backbone_length_m``
    in ``n_segments`` with tendons A-D at 0°, the thesis's endoscope. When given, their
    lengths and segment counts must add up to ``backbone_length_m`` and ``n_segments``, which
    keep describing the whole backbone, and the tendon and motor names carry the section's
    number (``A1``, ``B1``, ``A2``, ...; :func:`tdcr.plant.sections.twin_channels`)."""
    joint_sensor: bool = False
    """A second tracker sensor at each section joint (needs two or more sections): its
    x, y, z follow the tip's in every reading (``x_joint``, ``y_joint``, ``z_joint``)."""
    events: tuple[TwinEvent, ...] = ()
    """Changes scheduled on the twin's clock (:mod:`tdcr.plant.events`: a tip payload, a
    tendon's stiffness or slack, a long bent hold); ``()``: the twin never changes."""

    # --- tendons and low-level displacement control --------------------------------------
    tendon_offset_m: float = 0.006
    """Distance of the tendon holes from the backbone axis (m)."""
    tendon_stiffness_n_m: float = 450.0
    """Series stiffness of tendon plus displacement loop (N/m): kp of the position actuator."""
    tendon_damping_n_s_m: float = 2.0
    """Velocity feedback of the displacement loop (N·s/m): kv of the position actuator."""
    pretension_n: float = 0.15
    """Equal tension every tendon is reset to by the tension controller (N)."""
    tendon_force_max_n: float = 20.0
    """Largest pull a motor can exert (N); tendons can only pull."""
    tension_limit_n: float = 10.0
    """Safe tendon tension reported in the limits (N); exceeding it is a fault to act on."""
    motor_timeconst_s: float = 0.06
    """First-order lag of the motor's displacement loop (s)."""
    transport_delay_s: float = 0.185
    """Dead time between a command and the motor acting on it (s): bus, ROS, firmware.

    Calibrated with the motor lag and the structure's own lag to the thesis's 11-sample
    command→tip cross-correlation peak (fig. 3.8). It was 0.175 s until the hinges moved to
    the segment midpoints and the readings to their own time (issue 24): the backbone's first
    mode rose from 2.51 to 2.57 Hz and readings lost a stale 2.5 ms, which moved the peak to
    10 samples (interpolated 10.24, A→x); 0.185 s puts it at 10.64 (the old twin: 10.52)."""
    tendon_limit_mm: float = 8.0
    """Largest displacement command per tendon pair, both directions (mm)."""

    # --- stiction and creep --------------------------------------------------------------
    tendon_friction_n: float = 0.2
    """Coulomb friction of each tendon in the spacer holes (N); 0 disables stiction.

    Modelled as tendon-sheath friction: the tendon at the backbone only follows the motor
    once the tension change exceeds the friction, i.e. a play of half-width
    ``tendon_friction_n / tendon_stiffness_n_m`` in the tendon path.
    """
    creep_stiffness_ratio: float = 0.15
    """Stiffness of the relaxing (Maxwell) spring relative to the elastic one; 0 disables creep."""
    creep_timeconst_s: float = 600.0
    """Time constant with which the relaxing spring forgets its reference shape (s)."""

    # --- environment ---------------------------------------------------------------------
    gravity_m_s2: float = 9.81
    """Gravitational acceleration along -z (m/s²)."""
    tip_load_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant external force on the tip in world x, y, z (N), e.g. tissue contact."""
    wall_x_m: float | None = None
    """If set, a rigid wall at world x = this value (m) that the tip can touch."""

    # --- numerics and timing -------------------------------------------------------------
    physics_timestep_s: float = 0.0025
    """MuJoCo timestep (s); the control period must be an integer multiple of it."""
    control_rate_hz: float = TRACKER_RATE_HZ
    """Tracker rate (Hz); one `step` advances 1/rate seconds (thesis: 40 Hz)."""
    reset_tension_s: float = 3.0
    """Time the tension controller holds equal tension during a reset (s)."""
    reset_settle_s: float = 1.0
    """Time in displacement control at zero command after the tension phase (s)."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Tracker and load-cell model."""

    def __post_init__(self) -> None:
        if isinstance(self.sections, list):  # a list of sections is as good as a tuple
            object.__setattr__(self, "sections", tuple(self.sections))
        _validate(self)

    # --- derived quantities ----------------------------------------------------------------
    @property
    def friction_play_mm(self) -> float:
        """Half-width of the tendon play that the spacer-hole friction causes (mm)."""
        return 1000.0 * self.tendon_friction_n / self.tendon_stiffness_n_m

    @property
    def segment_length_m(self) -> float:
        """Length of one rigid segment (m); with :attr:`sections`, the backbone's mean (each
        section's own: :func:`tdcr.plant.sections.resolve_sections`)."""
        return self.backbone_length_m / self.n_segments

    @property
    def bending_stiffness_nm2(self) -> float:
        """Flexural rigidity EI of the twin's tube (N·m²): of every section that keeps the
        twin's tube fields."""
        return tube_bending_stiffness(self.outer_diameter_m, self.inner_diameter_m, self.youngs_modulus_pa)

    @property
    def joint_stiffness_nm_rad(self) -> float:
        """Elastic stiffness of one hinge, EI / segment length (N·m/rad)."""
        return self.bending_stiffness_nm2 / self.segment_length_m

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return round(1.0 / (self.control_rate_hz * self.physics_timestep_s))

    @property
    def control_period_s(self) -> float:
        """Time between two tracker readings (s)."""
        return 1.0 / self.control_rate_hz

    # --- variants and persistence -------------------------------------------------------------
    def perturbed(
        self,
        stiffness: float = 0.0,
        friction: float = 0.0,
        delay: float = 0.0,
        creep: float = 0.0,
        damping: float = 0.0,
    ) -> TwinConfig:
        """A variant with parameters scaled by ``1 + x`` for sim-to-real studies.

        ``stiffness=0.1`` makes the tube 10 % stiffer (every section's, also one with its own
        modulus); ``delay=-0.2`` shortens both motor lag and transport delay by 20 %;
        ``creep`` scales the relaxing spring.
        """
        sections = tuple(
            section
            if section.youngs_modulus_pa is None
            else dataclasses.replace(section, youngs_modulus_pa=section.youngs_modulus_pa * (1 + stiffness))
            for section in self.sections
        )
        return dataclasses.replace(
            self,
            sections=sections,
            youngs_modulus_pa=self.youngs_modulus_pa * (1 + stiffness),
            tendon_friction_n=self.tendon_friction_n * (1 + friction),
            motor_timeconst_s=self.motor_timeconst_s * (1 + delay),
            transport_delay_s=self.transport_delay_s * (1 + delay),
            creep_stiffness_ratio=self.creep_stiffness_ratio * (1 + creep),
            damping_time_s=self.damping_time_s * (1 + damping),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form of the configuration (tuples become lists). ``sections``,
        ``joint_sensor`` and ``events`` are left out at their defaults, so a single-section twin's form is
        what it was before sections existed (run fingerprints hash it)."""
        data = json.loads(json.dumps(dataclasses.asdict(self)))
        for name, default in (("sections", []), ("joint_sensor", False), ("events", [])):
            if data[name] == default:
                del data[name]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> TwinConfig:
        """Build a config from a mapping; unknown keys are an error naming the key."""
        values = dict(data)
        tracker_data = values.pop("tracker", {})
        _reject_unknown(cls, values, source)
        if not isinstance(tracker_data, Mapping):
            raise ConfigError(f"{source}: tracker must be a JSON object. Got {tracker_data!r}")
        _reject_unknown(TrackerConfig, tracker_data, f"{source}: tracker")
        if isinstance(values.get("tip_load_n"), list | tuple):
            values["tip_load_n"] = tuple(values["tip_load_n"])
        if "sections" in values:
            values["sections"] = _sections_from(values["sections"], source)
        if "events" in values:
            values["events"] = events_from(values["events"], source, ConfigError)
        try:
            return cls(**values, tracker=TrackerConfig(**tracker_data))
        except TypeError as error:
            raise ConfigError(f"{source}: {error}") from error

    @classmethod
    def load(cls, path: Path) -> TwinConfig:
        """Read a config written by :meth:`save` (or by hand: any subset of the fields)."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ConfigError(f"{path}: cannot read a JSON twin config ({error})") from error
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a JSON object of twin parameters")
        return cls.from_dict(data, source=str(path))

    def save(self, path: Path) -> None:
        """Write the resolved config as JSON (atomically: temp file + rename)."""
        from tdcr.io import write_text_atomic

        write_text_atomic(Path(path), json.dumps(self.to_dict(), indent=2) + "\n")


def _reject_unknown(cls: type, values: Mapping[str, Any], source: str) -> None:
    refuse_unknown_keys(values, (f.name for f in fields(cls)), f"{source}: unknown key(s)", ConfigError)


def _sections_from(data: Any, source: str) -> tuple[SectionConfig, ...]:
    """The sections of a config file: a list of objects of :class:`SectionConfig` fields."""
    if not isinstance(data, list | tuple):
        raise ConfigError(f"{source}: sections must be a list of section objects. Got {data!r}")
    sections = []
    for index, item in enumerate(data):
        where = f"{source}: sections[{index}]"
        if isinstance(item, SectionConfig):
            sections.append(item)
            continue
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where} must be an object of section fields. Got {item!r}")
        _reject_unknown(SectionConfig, item, where)
        try:
            sections.append(SectionConfig(**item))
        except TypeError as error:
            raise ConfigError(f"{where}: {error}") from error
    return tuple(sections)


_POSITIVE = (
    "backbone_length_m",
    "outer_diameter_m",
    "youngs_modulus_pa",
    "backbone_density_kg_m3",
    "spacer_radius_m",
    "spacer_thickness_m",
    "tendon_offset_m",
    "tendon_stiffness_n_m",
    "tendon_force_max_n",
    "tension_limit_n",
    "motor_timeconst_s",
    "tendon_limit_mm",
    "creep_timeconst_s",
    "physics_timestep_s",
    "control_rate_hz",
    "reset_tension_s",
)
_NON_NEGATIVE = (
    "inner_diameter_m",
    "damping_time_s",
    "spacer_density_kg_m3",
    "tip_mass_kg",
    "tendon_damping_n_s_m",
    "pretension_n",
    "transport_delay_s",
    "tendon_friction_n",
    "creep_stiffness_ratio",
    "gravity_m_s2",
    "reset_settle_s",
)


def _validate(config: TwinConfig) -> None:
    check_field_types(config, error=ConfigError)
    check_field_types(config.tracker, "tracker.", ConfigError)
    for name in _POSITIVE:
        value = getattr(config, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be a finite number > 0. Got {value!r}")
    for name in _NON_NEGATIVE:
        value = getattr(config, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name} must be a finite number >= 0. Got {value!r}")
    if not isinstance(config.seed, int) or isinstance(config.seed, bool) or config.seed < 0:
        raise ConfigError(f"seed must be an integer >= 0. Got {config.seed!r}")
    if not isinstance(config.n_segments, int) or config.n_segments < 2:
        raise ConfigError(f"n_segments must be an integer >= 2. Got {config.n_segments!r}")
    if config.inner_diameter_m >= config.outer_diameter_m:
        raise ConfigError(
            f"inner_diameter_m ({config.inner_diameter_m}) must be smaller than "
            f"outer_diameter_m ({config.outer_diameter_m})"
        )
    ratio = 1.0 / (config.control_rate_hz * config.physics_timestep_s)
    if abs(ratio - round(ratio)) > 1e-9:
        raise ConfigError(
            f"the control period 1/{config.control_rate_hz} s is not an integer multiple of "
            f"physics_timestep_s={config.physics_timestep_s}; choose e.g. 0.0025 or 0.00125"
        )
    if len(config.tip_load_n) != 3:
        raise ConfigError(f"tip_load_n must have 3 components (x, y, z). Got {config.tip_load_n!r}")
    if config.pretension_n >= config.tension_limit_n:
        raise ConfigError("pretension_n must be below tension_limit_n")
    tracker = config.tracker
    for name, value in dataclasses.asdict(tracker).items():
        if not math.isfinite(value):
            raise ConfigError(f"tracker.{name} must be a finite number. Got {value!r}")
    if not 0 <= tracker.dropout_max_probability <= 1:
        raise ConfigError("tracker.dropout_max_probability must lie in 0..1")
    if tracker.position_noise_mm < 0 or tracker.tension_noise_n < 0:
        raise ConfigError("tracker noise levels must be >= 0")
    if tracker.dropout_accel_width_m_s2 <= 0 or tracker.dropout_edge_radius_mm <= 0:
        raise ConfigError("tracker widths/radii must be > 0")
    _validate_sections(config)
    if not isinstance(config.events, tuple) or not all(isinstance(e, TwinEvent) for e in config.events):
        raise ConfigError(f"events must be a tuple of TwinEvent. Got {config.events!r}")
    for event in config.events:
        event.check(ConfigError)


def _validate_sections(config: TwinConfig) -> None:
    """The sections fit together and the backbone: lengths and segment counts add up, their
    tube is a tube, their holes do not coincide; a joint sensor needs a joint."""
    sections = config.sections
    if not isinstance(sections, tuple):
        raise ConfigError(f"sections must be a tuple of SectionConfig. Got {sections!r}")
    if config.joint_sensor and len(sections) < 2:
        raise ConfigError(
            "joint_sensor needs two or more sections (a sensor at the joint between them); "
            f"this config has {'one section' if sections else 'no sections'}"
        )
    if not sections:
        return
    for index, section in enumerate(sections):
        where = f"sections[{index}]"
        if not isinstance(section, SectionConfig):
            raise ConfigError(f"{where} must be a SectionConfig. Got {section!r}")
        check_field_types(section, f"{where}.", ConfigError)
        if not (math.isfinite(section.length_m) and section.length_m > 0):
            raise ConfigError(f"{where}.length_m must be a finite number > 0. Got {section.length_m!r}")
        if section.n_segments < 1:
            raise ConfigError(f"{where}.n_segments must be an integer >= 1. Got {section.n_segments!r}")
        if not math.isfinite(section.tendon_angle_deg):
            raise ConfigError(f"{where}.tendon_angle_deg must be finite. Got {section.tendon_angle_deg!r}")
        for name in ("outer_diameter_m", "youngs_modulus_pa"):
            value = getattr(section, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{where}.{name} must be a finite number > 0 or null. Got {value!r}")
        outer = config.outer_diameter_m if section.outer_diameter_m is None else section.outer_diameter_m
        inner = config.inner_diameter_m if section.inner_diameter_m is None else section.inner_diameter_m
        if not 0 <= inner < outer:
            raise ConfigError(f"{where}: inner diameter {inner} m must lie in [0, outer diameter {outer} m)")
    length = sum(section.length_m for section in sections)
    if not math.isclose(length, config.backbone_length_m, rel_tol=1e-9):
        raise ConfigError(
            f"the sections' lengths add up to {length:.6g} m, backbone_length_m is "
            f"{config.backbone_length_m:.6g} m: set backbone_length_m to their sum"
        )
    count = sum(section.n_segments for section in sections)
    if count != config.n_segments:
        raise ConfigError(
            f"the sections' n_segments add up to {count}, n_segments is {config.n_segments}: "
            "set n_segments to their sum"
        )
    angles = [section.tendon_angle_deg % 90.0 for section in sections]
    for i, first in enumerate(angles):
        for j in range(i + 1, len(angles)):
            gap = abs(first - angles[j])
            if min(gap, 90.0 - gap) < 1e-6:
                raise ConfigError(
                    f"sections[{i}] and sections[{j}] put tendon holes at the same angle "
                    f"({sections[i].tendon_angle_deg}° and {sections[j].tendon_angle_deg}°, modulo 90°): "
                    "rotate one, e.g. by 45°"
                )
