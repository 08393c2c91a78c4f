"""Dynamics behind the environment: the NARX model or any :class:`Plant`.

A backend turns motor commands (mm) into tracked positions (mm), one tracker period at a
time, and always returns a usable position: on the plant an invalid reading is either
extrapolated online (thesis eq. 3.7, clipped to the workspace) or skipped until a valid
one arrives ("valid only", a varying rate), as the thesis did for its two kinds of policy.
"""

from __future__ import annotations

import abc
import collections
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tdcr.control.frames import check_ensemble, check_workspace
from tdcr.plant import Channels, Plant, PlantError
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.coordinates import Workspace
from tdcr.plant.safety import SafeStop, safe_plant
from tdcr.sysid.narx import NarxModel, NarxSimulator, model_workspace, settled_history
from tdcr.sysid.repair import OnlineExtrapolator

InvalidMode = Literal["extrapolate", "valid_only"]


class TrackerLostError(PlantError):
    """No valid tracker reading for too many consecutive samples."""


@dataclass
class BackendStep:
    """What one backend step produced."""

    position_mm: np.ndarray
    measured: bool = True
    """False when the position was extrapolated from earlier ones."""
    clipped: bool = False
    skipped_readings: int = 0
    """Invalid readings waited through (valid-only mode)."""
    deadline_missed: bool = False
    """Real-time mode: this step started after its 25 ms slot."""
    interventions: tuple[str, ...] = ()
    """What the plant's safety layer did this step (clipped, rate_limited, tension_stop, ...)."""
    safe_stop: str | None = None
    """Why the safety layer reset the plant during this step (it ends the episode), or None.
    ``position_mm`` is then the reading that caused the stop (extrapolated if invalid), not
    the reset's: the transition ends where the action led."""


def neutral_or(command_mm: np.ndarray | None, channels: Channels) -> np.ndarray:
    """``command_mm`` as a float array, or the neutral command (0 mm on every motor)."""
    return np.zeros(channels.n_commands) if command_mm is None else np.asarray(command_mm, dtype=float)


class Backend(abc.ABC):
    """Commands in, positions out, one tracker period at a time.

    Its :attr:`channels` say how many commands it takes and outputs it gives (the plant's or
    the model's); the environment takes every width from them.
    """

    workspace: Workspace
    """Normalised coordinates of every output (one axis per output)."""
    tendon_limit_mm: float
    channels: Channels
    """Commands, tendons and outputs of the dynamics."""
    rate_hz: float = TRACKER_RATE_HZ

    def __init__(self, action_delay_steps: int) -> None:
        if action_delay_steps < 0:
            raise ValueError(f"action_delay_steps must be >= 0. Got {action_delay_steps}")
        self.action_delay_steps = action_delay_steps
        self._pending: collections.deque = collections.deque()

    def _delayed(self, command_mm: np.ndarray) -> np.ndarray:
        """The command to send now: the one decided ``action_delay_steps`` steps ago."""
        self._pending.append(np.asarray(command_mm, dtype=float))
        return self._pending.popleft()

    def _reset_delay(self, hold_mm: np.ndarray) -> None:
        self._pending = collections.deque([np.asarray(hold_mm, dtype=float)] * self.action_delay_steps)

    @property
    def nominal(self) -> Backend:
        """The same dynamics without randomisation, for targets, goals and evaluations."""
        return self

    def restore_initial_state(self, seed: int) -> bool:
        """Before a seeded env reset: return the dynamics to the state they were built in,
        their random generators re-derived from ``seed``, where they can. True if they did;
        False (the default) if they keep their memory: a real plant cannot forget its own;
        a NARX model restarts from its settled state at every :meth:`reset` anyway (the
        randomised backend's draws go on from its own generator)."""
        return False

    @abc.abstractmethod
    def reset(self, start_command_mm: np.ndarray | None) -> BackendStep:
        """Return to neutral (or settle at ``start_command_mm``); the first position."""

    @abc.abstractmethod
    def step(self, command_mm: np.ndarray) -> BackendStep:
        """Apply a command (one per motor of :attr:`channels`, mm), return the next position."""


class NarxBackend(Backend):
    """The identified NARX model as the dynamics (thesis: the simulated environment).

    Neutral is the model's own equilibrium at zero command, reached by settling from the
    identification run's rest position; a start command is settled for ``settle_s``.
    """

    def __init__(
        self,
        model: NarxModel,
        action_delay_steps: int = 0,
        settle_s: float = 3.0,
        workspace: Workspace | None = None,
    ) -> None:
        super().__init__(action_delay_steps)
        self.model = model
        self.channels = model.channels
        self.simulator = NarxSimulator(model)
        self.tendon_limit_mm = float(
            np.max(np.abs(np.column_stack([model.normaliser.u_min, model.normaliser.u_max])))
        )
        self.workspace = workspace or model_workspace(model)
        check_workspace(self.channels, self.workspace, "the NARX model backend")
        self.settle_steps = round(settle_s * self.rate_hz)
        self._settled: dict[tuple[float, ...], tuple[np.ndarray, np.ndarray]] = {}

    def settled_state(self, command_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Delay-line contents after holding ``command_mm`` from rest (cached per command)."""
        key = tuple(float(c) for c in command_mm)
        if key not in self._settled:
            self._settled[key] = settled_history(self.model, np.array(key), self.settle_steps)
        return self._settled[key]

    def reset(self, start_command_mm: np.ndarray | None) -> BackendStep:
        start = neutral_or(start_command_mm, self.channels)
        commands, positions = self.settled_state(start)
        self.simulator.reset(commands, positions)
        self._reset_delay(start)
        return BackendStep(positions[-1].copy())

    def step(self, command_mm: np.ndarray) -> BackendStep:
        limit = self.tendon_limit_mm
        clipped = bool(np.any(np.abs(command_mm) > limit))
        sent = np.clip(self._delayed(command_mm), -limit, limit)
        return BackendStep(self.simulator.step(sent), clipped=clipped)


class RandomisedNarxBackend(Backend):
    """Domain randomisation over identified models: at every reset one member of an ensemble
    of NARX models, an action delay of 0..``max_delay_steps`` steps and a tendon gain in
    [1 − ``gain_spread``, 1 + ``gain_spread``] are drawn. A policy trained on it must cope
    with every member's damping (e.g. the too-damped square-wave model and the livelier
    multisine one), with latency and with gain error, which is what it meets on the plant.

    Observations are normalised with the first member's workspace throughout; the start
    command is scaled by the episode's gain like every later command.
    """

    def __init__(
        self,
        members: list[NarxBackend],
        max_delay_steps: int,
        gain_spread: float,
        rng: np.random.Generator,
    ) -> None:
        if not members:
            raise ValueError("a randomised backend needs at least one NARX model")
        if max_delay_steps < 0 or not 0 <= gain_spread < 1:
            raise ValueError(
                "max_delay_steps must be >= 0 and gain_spread in [0, 1). "
                f"Got {max_delay_steps}, {gain_spread}"
            )
        super().__init__(0)
        self.members, self.max_delay_steps, self.gain_spread, self.rng = (
            members,
            max_delay_steps,
            gain_spread,
            rng,
        )
        check_ensemble([member.channels for member in members])
        self.workspace = members[0].workspace
        self.tendon_limit_mm = members[0].tendon_limit_mm
        self.channels = members[0].channels
        self.member, self.gain = members[0], 1.0
        self._nominal = NarxBackend(
            members[0].model, settle_s=members[0].settle_steps / members[0].rate_hz, workspace=self.workspace
        )

    @property
    def nominal(self) -> NarxBackend:
        """The first model with no delay and gain 1 (its own instance: draws never touch it)."""
        return self._nominal

    def reset(self, start_command_mm: np.ndarray | None) -> BackendStep:
        self.member = self.members[int(self.rng.integers(len(self.members)))]
        self.member.action_delay_steps = int(self.rng.integers(self.max_delay_steps + 1))
        self.gain = float(self.rng.uniform(1 - self.gain_spread, 1 + self.gain_spread))
        start = None if start_command_mm is None else np.asarray(start_command_mm, dtype=float) * self.gain
        return self.member.reset(start)

    def step(self, command_mm: np.ndarray) -> BackendStep:
        result = self.member.step(np.asarray(command_mm, dtype=float) * self.gain)
        return BackendStep(result.position_mm, clipped=result.clipped)


class PlantBackend(Backend):
    """Any :class:`Plant` (the twin or a bench) as the dynamics.

    Args:
        plant: the robot; put behind the safety layer (:func:`tdcr.plant.safety.safe_plant`,
            default limits) unless it already is. A safe stop ends the episode
            (:attr:`BackendStep.safe_stop`).
        invalid_mode: ``extrapolate`` (eq. 3.7, clipped to the workspace) or ``valid_only``
            (keep the command and wait for the next valid reading).
        action_delay_steps: tracker periods between deciding and sending an action; 1 is the
            thesis's synchronisation (the action computed from reading k goes out with k+1).
        settle_s: time a start command is held before an episode begins.
        realtime: pace steps at the tracker rate in wall-clock time and count missed slots.
        max_invalid_run: consecutive invalid readings after which the tracker is lost.
    """

    def __init__(
        self,
        plant: Plant,
        invalid_mode: InvalidMode = "extrapolate",
        action_delay_steps: int = 1,
        settle_s: float = 2.0,
        realtime: bool = False,
        max_invalid_run: int = 40,
    ) -> None:
        super().__init__(action_delay_steps)
        if invalid_mode not in ("extrapolate", "valid_only"):
            raise ValueError(f"invalid_mode must be 'extrapolate' or 'valid_only'. Got {invalid_mode!r}")
        self.plant = safe_plant(plant)
        limits = plant.limits
        self.channels = limits.channels
        self.workspace = Workspace.from_dict(limits.workspace_mm)
        check_workspace(self.channels, self.workspace, "the plant backend")
        self.tendon_limit_mm = limits.tendon_limit_mm
        self.rate_hz = limits.rate_hz
        self.invalid_mode = invalid_mode
        self.settle_s = settle_s
        self.realtime = realtime
        self.max_invalid_run = max_invalid_run
        self.extrapolator = OnlineExtrapolator(self.workspace.bounds_mm)
        self.deadline_misses = 0
        self._next_deadline: float | None = None
        self._invalid_run = 0

    def restore_initial_state(self, seed: int) -> bool:
        """The plant's initial state, seeded from ``seed``, if it is :attr:`~tdcr.plant.Plant.restorable`
        (the twin: True); a bench is left as it is (False)."""
        if not self.plant.restorable:
            return False
        self.plant.restore_initial_state(seed)
        return True

    def reset(self, start_command_mm: np.ndarray | None) -> BackendStep:
        reading = self.plant.reset()
        start = neutral_or(start_command_mm, self.channels)
        if start_command_mm is not None:
            reading = self.plant.hold(start, self.settle_s)
        self.extrapolator.reset()
        skipped = 0
        while not reading.valid:
            skipped = self._count_invalid(skipped)
            reading = self.plant.step(start)
        self.extrapolator.update(reading.position_mm)
        self._reset_delay(start)
        self._next_deadline = None
        self._invalid_run = 0
        return BackendStep(reading.position_mm.copy(), skipped_readings=skipped)

    def _count_invalid(self, run: int) -> int:
        if run + 1 >= self.max_invalid_run:
            raise TrackerLostError(f"no valid tracker reading for {self.max_invalid_run} samples")
        return run + 1

    def _interventions(self) -> tuple[str, ...]:
        """The safety layer's interventions of the last step."""
        return tuple(self.plant.last_interventions)

    def _pace(self) -> bool:
        """Wait for this step's slot in real-time mode; True if the slot was already past."""
        if not self.realtime:
            return False
        now = time.perf_counter()
        period = 1.0 / self.rate_hz
        if self._next_deadline is None:
            self._next_deadline = now + period
            return False
        missed = now > self._next_deadline
        if missed:
            self.deadline_misses += 1
            self._next_deadline = now + period
        else:
            time.sleep(self._next_deadline - now)
            self._next_deadline += period
        return missed

    def _last_stop(self) -> SafeStop | None:
        """The safety layer's safe stop of the last plant step."""
        return self.plant.last_stop

    def step(self, command_mm: np.ndarray) -> BackendStep:
        sent = self._delayed(command_mm)
        missed = self._pace()
        reading = self.plant.step(sent)
        skipped = 0
        if self.invalid_mode == "valid_only":
            while not reading.valid and self._last_stop() is None:
                skipped = self._count_invalid(skipped)
                reading = self.plant.step(sent)
        stop = self._last_stop()
        if stop is not None:  # the plant was reset: end the episode with what the action led to
            cause = stop.reading.position_mm if stop.reading is not None else None
            position, extrapolated = self.extrapolator.update(cause)
            return BackendStep(
                position.copy(),
                measured=not extrapolated,
                clipped=reading.clipped,
                skipped_readings=skipped,
                deadline_missed=missed,
                interventions=self._interventions(),
                safe_stop=stop.reason,
            )
        if self.invalid_mode == "valid_only":
            self.extrapolator.update(reading.position_mm)
            return BackendStep(
                reading.position_mm.copy(), True, reading.clipped, skipped, missed, self._interventions()
            )
        position, extrapolated = self.extrapolator.update(reading.position_mm)
        self._invalid_run = self._count_invalid(self._invalid_run) if extrapolated else 0
        return BackendStep(
            position.copy(), not extrapolated, reading.clipped, 0, missed, self._interventions()
        )
