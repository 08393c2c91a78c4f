"""The reaching environment on the NARX model, N copies stepped in one NumPy call.

:class:`BatchReachEnv` is an SB3 :class:`~stable_baselines3.common.vec_env.VecEnv` of
``n_envs`` :class:`~tdcr.envs.reach.ReachEnv` on the model backend: the same observation and
reward (the shared :func:`~tdcr.envs.reach.observation_frames` and
:func:`~tdcr.envs.reach.rewards`), the same tasks (each env has its own copy of the task)
and start states (the start command held for ``settle_s`` from the model's rest), the same
200-step truncation with SB3's automatic reset (``terminal_observation`` and
``TimeLimit.truncated`` in the info). The dynamics are one
:class:`~tdcr.sysid.narx.BatchNarxSimulator` per ensemble member.

With more than one model, a ``max_delay_steps`` or a ``gain_spread`` it is the batched
:class:`~tdcr.envs.backends.RandomisedNarxBackend`: per env and per episode the member, the
action delay (0..``max_delay_steps``) and the tendon gain are drawn, in the same order and
from the same kind of generator, so env ``i`` seeded with ``seed + i`` and randomised with
``randomisation_seed + i`` reproduces a ``ReachEnv`` built that way step by step (tested).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from tdcr.control.frames import FrameLayout, check_ensemble, check_workspace
from tdcr.envs.reach import check_goal_width, check_joint_penalty, observation_frames, rewards
from tdcr.envs.tasks import GlobalTask, LocalTask
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.coordinates import Workspace
from tdcr.sysid.narx import BatchNarxSimulator, NarxModel, model_workspace, settled_histories

NO_INFO = MappingProxyType({})
"""The info of an env in a step without an episode end: one shared, read-only empty mapping
(a fresh dict per env and step costs more than the dynamics at N = 1,024)."""


def tendon_limit_mm(model: NarxModel) -> float:
    """The largest command magnitude the model was identified with (the env's action scale)."""
    norm = model.normaliser
    return float(np.max(np.abs(np.concatenate([norm.u_min, norm.u_max]))))


class BatchReachEnv(VecEnv):
    """``n_envs`` reaching environments on NARX models, stepped together.

    Args:
        members: NARX models (one: the plain model backend; more: an ensemble).
        task: a :class:`LocalTask` or :class:`GlobalTask`, copied per env.
        n_envs: environments.
        history: frames stacked in the observation (10).
        action_delay_steps: fixed action delay when not randomising (the model backend's 0).
        max_delay_steps: randomisation per episode: the action delay is drawn from 0..max.
        gain_spread: randomisation per episode: the tendon gain is drawn from
            [1 − spread, 1 + spread].
        settle_s: how long a start command is held before the episode.
        seed: env ``i``'s task generator is seeded ``seed + i`` (SB3's convention).
        randomisation_seed: env ``i``'s randomisation generator is seeded ``randomisation_seed + i``.
        motion_penalty: the optional reward shaping of ``ReachEnv``: weight of the tip's motion.
        action_penalty: the optional reward shaping of ``ReachEnv``: weight of the action's change.
        joint_motion_penalty: ``ReachEnv``'s: weight of the joint sensor's motion.
        workspace: normalised coordinates (default: the first member's).

    Its widths (:attr:`channels`, :attr:`layout`) are the first member's; every member must
    have the same.
    """

    def __init__(
        self,
        members: Sequence[NarxModel],
        task: LocalTask | GlobalTask,
        n_envs: int,
        history: int = 10,
        action_delay_steps: int = 0,
        max_delay_steps: int = 0,
        gain_spread: float = 0.0,
        settle_s: float = 3.0,
        seed: int = 0,
        randomisation_seed: int = 0,
        motion_penalty: float = 0.0,
        action_penalty: float = 0.0,
        workspace: Workspace | None = None,
        joint_motion_penalty: float = 0.0,
    ) -> None:
        if not members:
            raise ValueError("a batched env needs at least one NARX model")
        if not isinstance(task, (LocalTask, GlobalTask)):
            raise ValueError(f"the batched env runs local or global tasks. Got {type(task).__name__}")
        if n_envs < 1 or history < 1:
            raise ValueError(f"n_envs and history must be >= 1. Got {n_envs}, {history}")
        if min(action_delay_steps, max_delay_steps) < 0 or not 0 <= gain_spread < 1:
            raise ValueError(
                "delays must be >= 0 and gain_spread in [0, 1). "
                f"Got {action_delay_steps}, {max_delay_steps}, {gain_spread}"
            )
        self.channels = members[0].channels
        """The first member's commands, tendons and outputs (every width of the env)."""
        check_ensemble([member.channels for member in members])
        self.layout = layout = FrameLayout.of(self.channels)
        check_joint_penalty(layout, self.channels.output_names, joint_motion_penalty)
        check_goal_width(task, layout, self.channels.output_names)
        observation_space = spaces.Box(
            np.tile(layout.low, history), np.tile(layout.high, history), dtype=np.float32
        )
        action_space = spaces.Box(-1.0, 1.0, (layout.n_commands,), dtype=np.float32)
        super().__init__(n_envs, observation_space, action_space)
        self.members = list(members)
        self.randomised = len(self.members) > 1 or max_delay_steps > 0 or gain_spread > 0
        self.max_delay_steps, self.gain_spread = max_delay_steps, gain_spread
        self.history, self.motion_penalty, self.action_penalty = history, motion_penalty, action_penalty
        self.joint_motion_penalty = joint_motion_penalty
        self.workspace = workspace or model_workspace(self.members[0])
        check_workspace(self.channels, self.workspace, "the batched env")
        self.tendon_limit_mm = tendon_limit_mm(self.members[0])
        self.settle_steps = round(settle_s * TRACKER_RATE_HZ)
        self.episode_steps = task.episode_steps
        self._limits = np.array([tendon_limit_mm(m) for m in self.members])
        self._simulators = [BatchNarxSimulator(m, n_envs) for m in self.members]
        self._tasks = [copy.deepcopy(task) for _ in range(n_envs)]
        self._weights = task.reward_weights
        self._task_rngs = [np.random.default_rng(seed + i) for i in range(n_envs)]
        self._draw_rngs = [np.random.default_rng(randomisation_seed + i) for i in range(n_envs)]
        depth = max(action_delay_steps, max_delay_steps) + 1
        self._pending = np.zeros((depth, n_envs, layout.n_commands))
        """Commands decided 0, 1, ... steps ago (gain applied), per env."""
        self.member = np.zeros(n_envs, dtype=int)
        self.delay = np.full(n_envs, action_delay_steps)
        self.gain = np.ones(n_envs)
        self._frames = np.zeros((n_envs, history, layout.size), dtype=np.float32)
        self._goals = np.zeros((n_envs, layout.goal_width))
        self._positions = np.zeros((n_envs, layout.n_outputs))
        self._actions = np.zeros((n_envs, layout.n_commands))
        self._steps = np.zeros(n_envs, dtype=int)
        self._returns = np.zeros(n_envs)
        self._requested: np.ndarray | None = None
        self._all = np.arange(n_envs)

    # --- episodes ------------------------------------------------------------------------------
    def _reset_envs(self, index: np.ndarray) -> None:
        """Start new episodes in envs ``index``: task draw, randomisation draw, settled start."""
        starts = np.zeros((len(index), self.layout.n_commands))
        for k, i in enumerate(index):
            start = self._tasks[i].reset(self._task_rngs[i])
            if self.randomised:
                rng = self._draw_rngs[i]
                self.member[i] = int(rng.integers(len(self.members)))
                self.delay[i] = int(rng.integers(self.max_delay_steps + 1))
                self.gain[i] = float(rng.uniform(1 - self.gain_spread, 1 + self.gain_spread))
            self._goals[i] = self._tasks[i].goal_mm(0)
            starts[k] = 0.0 if start is None else start
        self._actions[index] = starts / self.tendon_limit_mm
        sent = starts * self.gain[index, None]
        self._pending[:, index] = sent
        for m, (model, simulator) in enumerate(zip(self.members, self._simulators, strict=True)):
            mine = index[self.member[index] == m]
            if len(mine):  # settle each distinct start once (9 of them without a gain draw)
                unique, inverse = np.unique(sent[self.member[index] == m], axis=0, return_inverse=True)
                commands, positions = settled_histories(model, unique, self.settle_steps)
                simulator.reset(commands[inverse.ravel()], positions[inverse.ravel()], mine)
                self._positions[mine] = positions[inverse.ravel(), -1]
        frames = observation_frames(
            self.workspace, self._positions[index], self._actions[index], self._goals[index]
        )
        self._frames[index] = frames[:, None, :]
        self._steps[index] = 0
        self._returns[index] = 0.0

    def reset(self) -> np.ndarray:
        for i, seed in enumerate(self._seeds):
            if seed is not None:
                self._task_rngs[i] = np.random.default_rng(seed)
        self._reset_seeds()
        self._reset_envs(self._all)
        return self._frames.reshape(self.num_envs, -1).copy()

    # --- stepping ------------------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=float)
        expected = (self.num_envs, self.layout.n_commands)
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected}. Got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions must be finite; nothing was sent")
        self._requested = np.clip(actions, -1.0, 1.0)

    def step_wait(self):
        if self._requested is None:
            raise RuntimeError("step_wait() without step_async()")
        action, self._requested = self._requested, None
        self._pending[1:] = self._pending[:-1]
        self._pending[0] = action * self.tendon_limit_mm * self.gain[:, None]
        limit = self._limits[self.member, None]
        sent = np.clip(self._pending[self.delay, self._all], -limit, limit)
        if len(self.members) == 1:
            positions = self._simulators[0].step(sent)
        else:
            positions = np.empty((self.num_envs, self.layout.n_outputs))
            for m, simulator in enumerate(self._simulators):
                stepped = simulator.step(sent)
                positions[self.member == m] = stepped[self.member == m]
        reward = rewards(
            self.workspace,
            positions,
            self._goals,
            self._weights,
            self._positions,
            action,
            self._actions,
            self.motion_penalty,
            self.action_penalty,
            self.joint_motion_penalty,
        ).astype(np.float32)
        self._frames[:, 1:] = self._frames[:, :-1]
        self._frames[:, 0] = observation_frames(self.workspace, positions, action, self._goals)
        self._positions, self._actions = positions, action
        self._steps += 1
        self._returns += reward
        observations = self._frames.reshape(self.num_envs, -1).copy()
        infos: list[Any] = [NO_INFO] * self.num_envs
        done = self._steps >= self.episode_steps
        if done.any():
            finished = np.flatnonzero(done)
            for i in finished:
                infos[i] = {
                    "terminal_observation": observations[i].copy(),
                    "TimeLimit.truncated": True,
                    "episode": {"r": float(self._returns[i]), "l": int(self._steps[i])},
                }
            self._reset_envs(finished)
            observations[finished] = self._frames[finished].reshape(len(finished), -1)
        return observations, reward, done, infos

    # --- VecEnv bookkeeping (the envs are not separate objects) --------------------------------
    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"the batched env's envs share their attributes; cannot set {attr_name!r}")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"the batched env has no per-env objects to call {method_name!r} on")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
