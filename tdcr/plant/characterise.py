"""The twin's fidelity report: measure each bench behaviour the thesis describes.

The static map, the stiction loop and the creep hold are here; the delay
(:mod:`tdcr.plant.correlation`), the step response (:mod:`tdcr.plant.step_response`) and
the tracker dropouts (:mod:`tdcr.plant.dropouts`) have their own modules, since system
identification reuses the first two on recordings. Every analysis takes a
:class:`TwinConfig` (and a :class:`SafetyConfig`), drives a fresh :class:`MujocoTwin` through
the safety layer (:func:`safe_twin`; the ground truth is read from the twin behind it) and
returns a typed result with the raw series (for plots) and the figures of merit (for JSON
and tests). :func:`characterise` runs them all.

Widths come from the config's channels (:func:`~tdcr.plant.sections.twin_channels`): on a
twin with several sections every analysis drives all its motors (the others at 0 where one
motor is studied: pair 0 is the proximal section's A, ``A1``), and a lateral position is read
along the studied motor's pull direction (tip x for the A pair of a section at 0°).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from tdcr.plant.config import TwinConfig
from tdcr.plant.correlation import CrossCorrelation, cross_correlation
from tdcr.plant.dropouts import DropoutStatistics, dropout_statistics
from tdcr.plant.interface import Channels
from tdcr.plant.safety import SafePlant, SafetyConfig, safe_twin
from tdcr.plant.sections import pull_directions, twin_channels
from tdcr.plant.signals import triangle_levels
from tdcr.plant.step_response import StepResponse, motor_command, step_response

SETTLE_S = 3.0
"""Hold time before a steady state is read; shorter holds mistake ringing for hysteresis."""


def settled_position_mm(
    plant: SafePlant, command: tuple[float, ...], hold_s: float, average_s: float
) -> np.ndarray:
    """Hold ``command`` for ``hold_s``; the true tip position averaged over the last ``average_s``."""
    config = plant.plant.config
    samples = max(1, round(average_s * config.control_rate_hz))
    plant.hold(command, max(hold_s - average_s, config.control_period_s))
    positions = []
    for _ in range(samples):
        plant.step(command)
        positions.append(plant.plant.tip_position_mm())
    return np.mean(positions, axis=0)


# --- static map ---------------------------------------------------------------------------
@dataclass
class StaticMap:
    """Steady tip positions for commands on one motor's tendon pair (the others at 0)."""

    pair: int
    commands_mm: np.ndarray
    positions_mm: np.ndarray
    pair_name: str = ""
    """The motor's channel name (``""``: ``"AB"[pair]``, the single-section names)."""
    direction: tuple[float, float] | None = None
    """Unit (x, y) the motor's pull bends toward; the map reads the tip along it (``None``:
    +x for pair 0, +y for pair 1, the single-section twin's)."""

    def lateral_mm(self) -> np.ndarray:
        """Tip position along the pull direction at each level (mm)."""
        direction = self.direction or ((1.0, 0.0) if self.pair == 0 else (0.0, 1.0))
        return self.positions_mm[:, :2] @ np.asarray(direction, dtype=float)

    def metrics(self) -> dict:
        axis = self.lateral_mm()
        mirrored = axis[::-1]
        return {
            "pair": self.pair_name or "AB"[self.pair],
            "lateral_range_mm": [float(axis.min()), float(axis.max())],
            "monotone": bool(np.all(np.diff(axis) > 0)),
            "asymmetry_mm": float(np.max(np.abs(axis + mirrored))),
            "rise_at_limit_mm": float(self.positions_mm[-1, 2] - self.positions_mm[len(axis) // 2, 2]),
        }


def static_map(
    config: TwinConfig, pair: int = 0, n_levels: int = 17, safety: SafetyConfig | None = None
) -> StaticMap:
    """Settle at ``n_levels`` commands from -limit to +limit on motor ``pair`` (0 = A/D,
    1 = B/C; with sections 2 = A2, ...), the other motors at 0.

    Each level starts from a tension reset and is reached by a 2 s ramp (a step would
    ring, and stiction would freeze a random point of the ringing), then held 3 s.
    """
    plant = safe_twin(config, safety)
    channels = plant.limits.channels
    if not 0 <= pair < channels.n_commands:
        raise ValueError(f"pair must be a motor index 0..{channels.n_commands - 1}. Got {pair}")
    commands = np.linspace(-config.tendon_limit_mm, config.tendon_limit_mm, n_levels)
    positions = []
    for level in commands:
        plant.reset()
        target = motor_command(channels.n_commands, pair, level)
        positions.append(ramp_and_settle_mm(plant, target))
    direction = tuple(float(v) for v in pull_directions(config)[pair])
    return StaticMap(pair, commands, np.array(positions), channels.command_names[pair], direction)


def ramp_and_settle_mm(plant: SafePlant, target_mm: np.ndarray, ramp_s: float = 2.0) -> np.ndarray:
    """Ramp linearly from 0 to ``target_mm`` over ``ramp_s``, then settle; true tip (mm)."""
    n = round(ramp_s * plant.limits.rate_hz)
    for k in range(1, n + 1):
        plant.step(target_mm * k / n)
    return settled_position_mm(plant, tuple(target_mm), SETTLE_S, 0.5)


# --- stiction: hysteresis loop ------------------------------------------------------------
@dataclass
class HysteresisLoop:
    """Quasi-static triangular sweep of pair A/D (motor 0), with and without tendon friction;
    ``x`` is the settled tip along that motor's pull direction (tip x at 0°)."""

    commands_mm: np.ndarray
    x_with_friction_mm: np.ndarray
    x_without_friction_mm: np.ndarray
    cycle: slice
    """Indices of one closed cycle +A → -A → +A."""

    @staticmethod
    def loop_area(u: np.ndarray, x: np.ndarray) -> float:
        """Enclosed area of the closed curve (u, x) by the shoelace formula (mm²)."""
        return float(0.5 * abs(np.dot(u, np.roll(x, -1)) - np.dot(x, np.roll(u, -1))))

    def residual_at_zero_mm(self, x: np.ndarray) -> float:
        """Half the gap between the descending and ascending branch at u = 0."""
        u = self.commands_mm[self.cycle]
        xc = x[self.cycle]
        zeros = np.nonzero(np.isclose(u, 0.0))[0]
        return float(abs(xc[zeros[0]] - xc[zeros[-1]]) / 2)

    def metrics(self) -> dict:
        u = self.commands_mm[self.cycle]
        return {
            "loop_area_with_friction_mm2": self.loop_area(u, self.x_with_friction_mm[self.cycle]),
            "loop_area_without_friction_mm2": self.loop_area(u, self.x_without_friction_mm[self.cycle]),
            "residual_at_zero_with_friction_mm": self.residual_at_zero_mm(self.x_with_friction_mm),
            "residual_at_zero_without_friction_mm": self.residual_at_zero_mm(self.x_without_friction_mm),
        }


def _sweep_x(
    config: TwinConfig, levels: np.ndarray, hold_s: float, safety: SafetyConfig | None
) -> np.ndarray:
    plant = safe_twin(config, safety)
    plant.reset()
    width = plant.limits.channels.n_commands
    direction = pull_directions(config)[0]
    return np.array(
        [
            settled_position_mm(plant, tuple(motor_command(width, 0, level)), hold_s, 0.5)[:2] @ direction
            for level in levels
        ]
    )


def hysteresis_loop(
    config: TwinConfig, step_mm: float = 0.5, hold_s: float = 1.5, safety: SafetyConfig | None = None
) -> HysteresisLoop:
    """Sweep 0 → +L → -L → +L → 0 in ``step_mm`` increments, each held ``hold_s``.

    Creep is switched off in both runs so the loop isolates stiction.
    """
    base = dataclasses.replace(config, creep_stiffness_ratio=0.0)
    levels = triangle_levels(config.tendon_limit_mm, step_mm)
    n = round(config.tendon_limit_mm / step_mm)
    with_friction = _sweep_x(base, levels, hold_s, safety)
    without = _sweep_x(dataclasses.replace(base, tendon_friction_n=0.0), levels, hold_s, safety)
    return HysteresisLoop(levels, with_friction, without, slice(n, 5 * n))


# --- creep: the thesis's hour-long hold ----------------------------------------------------
@dataclass
class CreepExperiment:
    """Rest positions after 5 resets, an hour's hold in a stressed pose, and 5 more resets.

    Three runs: creep alone (friction off), neither (friction and creep off: the control),
    and the full twin (stiction also shifts the rest position after a bent hold).
    """

    hold_command_mm: tuple[float, ...]
    hold_s: float
    rests_mm: dict[str, tuple[np.ndarray, np.ndarray]]
    """Per run, the rest positions (resets × 3) before and after the hold."""

    @staticmethod
    def shift(before: np.ndarray, after: np.ndarray) -> float:
        return float(np.linalg.norm(after.mean(axis=0) - before.mean(axis=0)))

    def metrics(self) -> dict:
        before, after = self.rests_mm["creep_only"]
        return {
            "hold_command_mm": list(self.hold_command_mm),
            "hold_s": self.hold_s,
            "mean_rest_before_mm": before.mean(axis=0).tolist(),
            "mean_rest_after_mm": after.mean(axis=0).tolist(),
            **{f"rest_shift_{run}_mm": self.shift(*rests) for run, rests in self.rests_mm.items()},
        }


def _resets_hold_resets(
    config: TwinConfig, command: tuple[float, ...], hold_s: float, resets: int, safety: SafetyConfig | None
) -> tuple[np.ndarray, np.ndarray]:
    plant = safe_twin(config, safety)

    def rest_positions() -> np.ndarray:
        rests = []
        for _ in range(resets):
            plant.reset()
            rests.append(plant.plant.tip_position_mm())
        return np.array(rests)

    before = rest_positions()
    plant.hold(command, hold_s)
    return before, rest_positions()


def creep_experiment(
    config: TwinConfig,
    hold_command_mm: tuple[float, ...] | None = None,
    hold_s: float = 3600.0,
    resets: int = 5,
    safety: SafetyConfig | None = None,
) -> CreepExperiment:
    """Thesis fig. 4.1: reset ×5, hold a bent pose for ``hold_s``, reset ×5.

    ``hold_command_mm`` ``None``: motor 0 at 8 mm, the others at 0 (the thesis's (8, 0)).
    """
    if hold_command_mm is None:
        hold_command_mm = tuple(float(v) for v in motor_command(twin_channels(config).n_commands, 0, 8.0))
    frictionless = dataclasses.replace(config, tendon_friction_n=0.0)
    runs = {
        "creep_only": frictionless,
        "no_creep": dataclasses.replace(frictionless, creep_stiffness_ratio=0.0),
        "full_twin": config,
    }
    rests = {
        name: _resets_hold_resets(run, hold_command_mm, hold_s, resets, safety) for name, run in runs.items()
    }
    return CreepExperiment(hold_command_mm, hold_s, rests)


# --- all together ----------------------------------------------------------------------------
@dataclass
class Characterisation:
    """Every analysis of the fidelity report."""

    static_map: StaticMap
    cross_correlation: CrossCorrelation
    step_response: StepResponse
    hysteresis: HysteresisLoop
    creep: CreepExperiment
    dropouts: DropoutStatistics
    safety: dict = dataclasses.field(default_factory=dict)
    """The safety layer's config every analysis ran under."""
    channels: Channels | None = None
    """The twin's motors and outputs (figure labels); ``None``: the single-section names."""

    def metrics(self) -> dict:
        """Figures of merit of every analysis and the safety config, JSON-ready."""
        return {**{name: getattr(self, name).metrics() for name in ANALYSES}, "safety": self.safety}


ANALYSES = {
    "static_map": static_map,
    "cross_correlation": cross_correlation,
    "step_response": step_response,
    "hysteresis": hysteresis_loop,
    "creep": creep_experiment,
    "dropouts": dropout_statistics,
}
"""Every analysis of the report, by the name its results carry."""


def characterise(
    config: TwinConfig, progress: bool = False, safety: SafetyConfig | None = None
) -> Characterisation:
    """Run the whole fidelity report (about 10 minutes of simulated time, ~20 s here)."""
    safety = safety or SafetyConfig()
    results = {}
    with tqdm(ANALYSES.items(), desc="characterise", unit="analysis", disable=not progress) as bar:
        for name, analysis in bar:
            bar.set_postfix_str(name)
            results[name] = analysis(config, safety=safety)
    return Characterisation(
        **results, safety=safe_twin(config, safety).description(), channels=twin_channels(config)
    )
