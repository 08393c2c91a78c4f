"""The MuJoCo twin of the tendon-driven endoscope, behind the :class:`Plant` protocol.

What each bench behaviour comes from:

* antagonistic pairs and a smooth, monotone static map: four pull-only position actuators
  on spatial tendons through the spacer holes (the released tendon goes slack);
* motor lag and transport delay: the actuators' ``timeconst`` and ``delay``;
* less damping than a smooth model: lightly damped hinges (first mode ≈ 3 Hz);
* stiction in the spacer holes: tendon-sheath friction as a play (backlash) operator
  between motor and tendon, of half-width friction / tendon stiffness. (MuJoCo's tendon
  ``frictionloss`` is a soft constraint: at its default impedance it acts like damping,
  and stiff enough to stick it drove a numerical limit cycle at a 2.5 ms timestep);
* creep: each hinge has a second, relaxing spring (a Maxwell element) whose reference
  shape follows the current shape with a time constant of minutes. MuJoCo lets us write
  the spring reference (``qpos_spring``) at run time; we advance the reference exactly at
  every control step, and analytically while the robot holds a pose (:meth:`hold`);
* the EM tracker and load cells: :mod:`tdcr.plant.tracker`.

A config with :attr:`TwinConfig.sections` gives a multi-section twin (:mod:`tdcr.plant.sections`):
two motors per section, each driving one antagonistic pair of that section's tendons, the
same play and lag per tendon, the same tension reset of every tendon, and the tracker reading
the tip and, with :attr:`TwinConfig.joint_sensor`, each section joint. Its widths are in
:attr:`MujocoTwin.channels` (from :func:`~tdcr.plant.sections.twin_channels`).

Long module: one class, the Plant protocol on MuJoCo, with the physics state it must save and
restore exactly; the two functions after it only settle such a twin.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import mujoco
import numpy as np

from tdcr.plant.config import ConfigError, TwinConfig
from tdcr.plant.events import TwinEvent
from tdcr.plant.interface import (
    Plant,
    PlantDivergenceError,
    PlantLimits,
    PlantNotReadyError,
    Reading,
    check_command,
)
from tdcr.plant.mjcf import build_mjcf
from tdcr.plant.sections import pair_to_tendons, sensor_sites, twin_channels, workspace_commands
from tdcr.plant.tracker import Tracker

_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
)

_PHYSICS_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""What a checkpoint saves of MuJoCo's data: everything ``mj_step`` integrates from."""
_MUTABLE_MODEL_FIELDS = ("qpos_spring", "actuator_gainprm", "actuator_biasprm", "body_mass")
"""Model fields the twin writes at run time (creep reference; tension vs displacement mode)."""

_HOLD_SETTLE_S = 3.0
"""Simulated time a hold runs in full physics before creep is advanced analytically."""
_HOLD_CHUNKS = 12
"""Analytic creep chunks per hold; the shape is re-settled between chunks."""
_HOLD_RESETTLE_S = 0.5
"""Physics time simulated after each analytic chunk to follow the drifting reference."""


class MujocoTwin(Plant):
    """A physics twin of the tendon-driven endoscope (thesis §3.2): one section by default,
    several with :attr:`TwinConfig.sections`.

    Args:
        config: physical parameters; see :class:`TwinConfig` for units and defaults.
        strict: refuse out-of-range commands instead of clipping them.
    """

    simulated_hold = True

    def __init__(self, config: TwinConfig | None = None, strict: bool = False) -> None:
        self.config = config or TwinConfig()
        self.strict = strict
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(self.config))
        self.data = mujoco.MjData(self.model)
        self.clip_count = 0
        self.channels = twin_channels(self.config)
        """The twin's motors, tendons and tracked coordinates (from its config's sections)."""
        self._n_tendons = self.channels.n_tendons
        self._tip_site = self.model.site("tip").id
        self._joint_sites = [self.model.site(name).id for name in sensor_sites(self.config)[1:]]
        self._tip_body = self.model.body(f"seg{self.config.n_segments}").id
        self._elastic_stiffness = self.config.joint_stiffness_nm_rad
        self._creep_ratio = self.config.creep_stiffness_ratio
        unknown = {e.tendon for e in self.config.events if e.tendon} - set(self.channels.tendons)
        if unknown:
            raise ConfigError(
                f"events name tendons {sorted(unknown)}; this twin's are {list(self.channels.tendons)}"
            )
        self._start(np.random.default_rng(self.config.seed))

    def _start(self, tracker_rng: np.random.Generator) -> None:
        """The state of a fresh twin (beside MuJoCo's data and model), with this tracker generator."""
        self.time_s = 0.0
        self._tracker = Tracker(self.config.tracker, tracker_rng)
        self._creep_reference = np.zeros(self.model.nq)
        self._zero_length_m = np.zeros(self._n_tendons)
        self._tendon_side_mm = np.zeros(self._n_tendons)
        self._last_velocity = np.zeros(3)
        self.last_acceleration_m_s2 = 0.0
        """Mean tip acceleration over the last sample interval (what the tracker saw)."""
        self._ready = False
        self._tendon_kp = np.full(self._n_tendons, self.config.tendon_stiffness_n_m)
        self._pending_events = sorted(self.config.events, key=lambda event: event.at_s)
        self._apply_tip_load()

    # --- protocol -----------------------------------------------------------------------
    @property
    def limits(self) -> PlantLimits:
        """Rate, tendon and tension limits, and the workspace measured at ±limit."""
        return PlantLimits(
            rate_hz=self.config.control_rate_hz,
            tendon_limit_mm=self.config.tendon_limit_mm,
            tension_limit_n=self.config.tension_limit_n,
            workspace_mm=measure_workspace(self.config),
            channels=self.channels,
        )

    def reset(self) -> Reading:
        """Tension-controlled reset: pull every tendon with the pretension, then re-zero.

        The tension controller holds equal tension for ``reset_tension_s``; the shape the
        backbone settles into depends on its history (stiction, creep). The displacement
        zero is then taken there and the robot settles for ``reset_settle_s`` at zero.
        """
        self._ready = True
        for warning in _DIVERGENCE_WARNINGS:
            self.data.warning[warning].number = 0
        self._set_tension_mode(True)
        for _ in range(self._control_steps(self.config.reset_tension_s)):
            self.data.ctrl[:] = np.tile(self._tension_equivalent_ctrl(), 2)
            self._advance()
        self._zero_length_m = self._tension_equivalent_ctrl()
        self._tendon_side_mm[:] = 0.0
        self._set_tension_mode(False)
        return self._step_for(np.zeros(self.channels.n_commands), self.config.reset_settle_s)

    def step(self, command: object) -> Reading:
        """Send one displacement per motor (mm; ``channels.command_names``: A and B for one
        section), advance 1/rate s, return the reading."""
        if not self._ready:
            raise PlantNotReadyError("call reset() before step(): the plant has no displacement zero")
        while self._pending_events and self.time_s >= self._pending_events[0].at_s:
            self.apply_event(self._pending_events.pop(0))
        sent, clipped = check_command(command, self.config.tendon_limit_mm, self.strict, self.channels)
        self.clip_count += int(clipped)
        motor = pair_to_tendons(sent)
        play = self.config.friction_play_mm
        self._tendon_side_mm = np.clip(self._tendon_side_mm, motor - play, motor + play)
        n = self._n_tendons
        self.data.ctrl[:n] = self._zero_length_m - self._tendon_side_mm / 1000.0
        self.data.ctrl[n:] = self._zero_length_m - motor / 1000.0
        self._advance()
        return self._read(sent, clipped)

    def hold(self, command: object, duration_s: float) -> Reading:
        """Hold a command for ``duration_s``; hours cost a few seconds of compute.

        The first ``3 s`` are simulated in full. The rest of the hold is a steady state in
        which only the creep reference moves: it is advanced analytically in chunks (the
        exact solution of its first-order relaxation for a fixed shape), re-settling the
        physics for 0.5 s after each chunk. The tracker is not sampled during the analytic
        part, and the plant clock advances by the full ``duration_s``.
        """
        if duration_s <= _HOLD_SETTLE_S:
            return self._step_for(command, duration_s)
        reading = self._step_for(command, _HOLD_SETTLE_S)
        chunk_s = (duration_s - _HOLD_SETTLE_S) / _HOLD_CHUNKS
        resettle_s = min(_HOLD_RESETTLE_S, chunk_s)
        for _ in range(_HOLD_CHUNKS):
            self._relax_creep(chunk_s - resettle_s)
            self.time_s += chunk_s - resettle_s
            reading = self._step_for(command, resettle_s)
        return reading

    def apply_event(self, event: TwinEvent) -> None:
        """Make ``event`` happen now (:mod:`tdcr.plant.events`; scheduled ones happen by
        themselves in :meth:`step`)."""
        if event.kind == "tip_payload":
            self.model.body_mass[self._tip_body] += event.value
        elif event.kind == "bent_hold":
            self.hold(event.command_mm, event.value)
        else:
            tendon = self.channels.tendons.index(event.tendon)
            if event.kind == "tendon_slack":
                self._zero_length_m[tendon] += event.value / 1000.0
            else:
                self._tendon_kp[tendon] *= event.value
                if self.model.actuator_gainprm[tendon, 0] > 0:  # displacement control: the new gain now
                    self.model.actuator_gainprm[tendon, 0] = self._tendon_kp[tendon]
                    self.model.actuator_biasprm[tendon, 1] = -self._tendon_kp[tendon]

    # --- initial state ----------------------------------------------------------------------
    restorable = True

    def restore_initial_state(self, seed: int) -> None:
        """Return to the state a fresh twin of this config is in, its tracker generator seeded
        from ``(config.seed, seed)``: MuJoCo's data (``mj_resetData``), the model fields the
        twin changes at run time (creep reference, tension/displacement mode), the creep
        state, the stiction play, the displacement zero, the motor and delay state, the clock
        and the tip load. Call :meth:`reset` next, as on a fresh twin; from there the same
        ``seed`` and commands give bit-identical readings. ``clip_count`` keeps counting."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0. Got {seed!r}")
        fresh = mujoco.MjModel.from_xml_string(build_mjcf(self.config))
        mujoco.mj_resetData(self.model, self.data)
        for name in _MUTABLE_MODEL_FIELDS:
            getattr(self.model, name)[...] = getattr(fresh, name)
        self._start(np.random.default_rng([self.config.seed, int(seed)]))

    # --- state for checkpoints ------------------------------------------------------------
    physics_attributes = ("model", "data")
    """Attributes whose state :meth:`physics_state` holds (the rest are plain values)."""

    def physics_state(self) -> dict[str, np.ndarray]:
        """The simulator's mutable state as arrays: MuJoCo's integration state (time, qpos,
        qvel, act, warm start, controls, applied forces; ``mj_getState``), the model fields
        the twin changes at run time (creep reference, tension/displacement mode) and the
        divergence-warning counters. With :meth:`restore_physics_state`, a twin continues
        bit for bit (everything derived is recomputed from it)."""
        state = np.empty(mujoco.mj_stateSize(self.model, _PHYSICS_STATE))
        mujoco.mj_getState(self.model, self.data, state, _PHYSICS_STATE)
        return {
            "integration": state,
            "warnings": np.array([self.data.warning[w].number for w in _DIVERGENCE_WARNINGS]),
            **{name: getattr(self.model, name).copy() for name in _MUTABLE_MODEL_FIELDS},
        }

    def restore_physics_state(self, state: dict[str, np.ndarray]) -> None:
        """Undo :meth:`physics_state` (of a twin of the same config); ValueError if it does not fit."""
        expected = self.physics_state()
        for name, value in expected.items():
            given = state.get(name)
            if not isinstance(given, np.ndarray) or given.shape != value.shape:
                raise ValueError(
                    f"physics state {name!r} has shape {np.shape(given)}, expected {value.shape}"
                )
        mujoco.mj_setState(self.model, self.data, state["integration"], _PHYSICS_STATE)
        for w, number in zip(_DIVERGENCE_WARNINGS, state["warnings"], strict=True):
            self.data.warning[w].number = int(number)
        for name in _MUTABLE_MODEL_FIELDS:
            getattr(self.model, name)[...] = state[name]
        mujoco.mj_forward(self.model, self.data)  # positions and forces of the restored state

    # --- internals ------------------------------------------------------------------------
    def _step_for(self, command: object, duration_s: float) -> Reading:
        """Step with a constant command for ``duration_s`` (at least one step)."""
        reading = self.step(command)
        for _ in range(self._control_steps(duration_s) - 1):
            reading = self.step(command)
        return reading

    def _control_steps(self, duration_s: float) -> int:
        return max(1, round(duration_s * self.config.control_rate_hz))

    def _apply_tip_load(self) -> None:
        self.data.xfrc_applied[self._tip_body, :3] = self.config.tip_load_n

    def _set_tension_mode(self, tension: bool) -> None:
        """Switch the low-level loop between tension control and displacement control."""
        kp, kv = self._tendon_kp, self.config.tendon_damping_n_s_m
        drives = slice(0, self._n_tendons)
        if tension:
            self.model.actuator_gainprm[drives, 0] = 0.0
            self.model.actuator_biasprm[drives, :3] = [-self.config.pretension_n, 0.0, -kv]
        else:
            self.model.actuator_gainprm[drives, 0] = kp
            self.model.actuator_biasprm[drives, 0] = 0.0
            self.model.actuator_biasprm[drives, 1] = -kp
            self.model.actuator_biasprm[drives, 2] = -kv
            self.data.act[:] = np.tile(self._zero_length_m, 2)

    def _tension_equivalent_ctrl(self) -> np.ndarray:
        """Motor set-points that would pull each tendon with the pretension where it is now."""
        return self.data.ten_length.copy() - self.config.pretension_n / self._tendon_kp

    def _advance(self) -> None:
        """One control period of physics, then the creep update; raise on divergence.

        After ``mj_step`` MuJoCo's derived quantities (site positions, velocities, tendon
        lengths, actuator forces) are those of the start of the last substep, one physics
        timestep older than the state; ``mj_forward`` recomputes them from the state, so a
        reading's position, the tip velocity the tracker's dropout model sees and the tensions
        belong to its ``time_s``. It writes no state (not the solver's warm start either): the
        trajectory is what it was without it, bit for bit.
        """
        mujoco.mj_step(self.model, self.data, nstep=self.config.substeps)
        mujoco.mj_forward(self.model, self.data)
        diverged = [w for w in _DIVERGENCE_WARNINGS if self.data.warning[w].number > 0]
        if diverged:
            self._ready = False
            names = ", ".join(mujoco.mjtWarning(w).name for w in diverged)
            raise PlantDivergenceError(
                f"MuJoCo simulation diverged at t={self.time_s:.3f} s ({names}); "
                "reduce physics_timestep_s or loads, then reset() or rebuild the twin"
            )
        self.time_s += self.config.control_period_s
        self._relax_creep(self.config.control_period_s)

    def _relax_creep(self, duration_s: float) -> None:
        """Exact first-order relaxation of the creep reference toward the current shape."""
        if self._creep_ratio == 0 or duration_s <= 0:
            return
        shape = self.data.qpos
        decay = math.exp(-duration_s / self.config.creep_timeconst_s)
        self._creep_reference = shape + (self._creep_reference - shape) * decay
        ratio = self._creep_ratio
        self.model.qpos_spring[:] = ratio * self._creep_reference / (1 + ratio)

    def tip_position_mm(self) -> np.ndarray:
        """True (noise-free) tip position (mm); for analyses, not for controllers."""
        return self.data.site_xpos[self._tip_site] * 1000.0

    def joint_position_mm(self) -> np.ndarray:
        """True positions (mm) of the joint sensors, one x, y, z after another (empty without
        :attr:`TwinConfig.joint_sensor`)."""
        return self.data.site_xpos[self._joint_sites].ravel() * 1000.0

    def tracked_position_mm(self) -> np.ndarray:
        """True (noise-free) value of every tracked coordinate, in ``channels.outputs`` order."""
        if not self._joint_sites:
            return self.tip_position_mm()
        return np.concatenate([self.tip_position_mm(), self.joint_position_mm()])

    def tip_velocity_m_s(self) -> np.ndarray:
        """True linear velocity of the tip (m/s)."""
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tip_site, velocity, 0)
        return velocity[3:].copy()

    def _read(self, sent: np.ndarray, clipped: bool) -> Reading:
        velocity = self.tip_velocity_m_s()
        acceleration = float(np.linalg.norm(velocity - self._last_velocity)) / self.config.control_period_s
        self._last_velocity = velocity
        self.last_acceleration_m_s2 = acceleration
        n = self._n_tendons
        tension = np.maximum(-self.data.actuator_force[:n], 0.0)
        displacement = (self._zero_length_m - self.data.act[n:]) * 1000.0
        position, measured_tension = self._tracker.sample(self.tracked_position_mm(), acceleration, tension)
        return Reading(
            time_s=self.time_s,
            position_mm=position,
            tendon_displacement_mm=displacement,
            tendon_tension_n=measured_tension,
            command_mm=sent.copy(),
            clipped=clipped,
        )


def settled_positions_mm(
    config: TwinConfig, command_mm: tuple[float, ...], hold_s: float = 3.0, average_s: float = 0.0
) -> np.ndarray:
    """True tracked coordinates (mm; the tip's x, y, z first, then a joint sensor's) of a
    fresh twin of ``config`` after a tension reset and a ``hold_s`` hold of ``command_mm``,
    simulated in full (ringing must die out before a steady state is read; with a payload at
    the tip that takes 10–15 s, see docs/twin.md), averaged over its last ``average_s`` (0: the
    last reading).

    A fresh twin per call: with stiction and creep the result would otherwise depend on
    what the twin did before. (The twin's own metadata: it drives the raw twin, not the
    safety layer, whose construction reads these limits; the commands are constant and
    within the tendon limit.)
    """
    twin = MujocoTwin(config)
    twin.reset()
    steps, averaged = twin._control_steps(hold_s), twin._control_steps(average_s)
    tracked = []
    for step in range(steps):
        twin.step(command_mm)
        if step >= steps - averaged:
            tracked.append(twin.tracked_position_mm())
    return np.mean(tracked, axis=0)


@functools.lru_cache(maxsize=16)
def measure_workspace(config: TwinConfig) -> dict[str, tuple[float, float]]:
    """Range of each true tracked coordinate (mm; the tip's, a joint sensor's) over
    :func:`workspace_commands`: the 3×3 grid {-L, 0, L}² for one section; for more, the points
    of that grid that bend the backbone furthest (on the two-section example the bounds of
    the whole 3⁴ grid, docs/two-section.md). Each point is held 3 s from a tension reset of a
    fresh twin (:func:`settled_positions_mm`): the bounds do not depend on the order of the
    points. Cached per config."""
    grid = workspace_commands(config)
    nominal = replace(config, events=())  # the robot's workspace, before anything happens to it
    stacked = np.array([settled_positions_mm(nominal, command) for command in grid])
    names = twin_channels(config).output_names
    return {name: (float(stacked[:, i].min()), float(stacked[:, i].max())) for i, name in enumerate(names)}
