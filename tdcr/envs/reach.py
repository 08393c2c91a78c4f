"""The reaching environment (thesis §3.5.1), with a model or plant backend and a task."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tdcr.envs.backends import Backend, BackendStep
from tdcr.envs.tasks import Task
from tdcr.plant.coordinates import Workspace

FRAME = 9
"""Values per observation frame: position (3), previous action (2), unit vector (3), distance (1)."""
FRAME_LOW = np.array([-2, -2, -2, -1, -1, -1, -1, -1, 0], dtype=np.float32)
FRAME_HIGH = np.array([3, 3, 3, 1, 1, 1, 1, 1, 5], dtype=np.float32)
"""Bounds of one frame (the observation space's, per frame)."""


def observation_frames(
    workspace: Workspace, position_mm: np.ndarray, previous_action: np.ndarray, goal_mm: np.ndarray
) -> np.ndarray:
    """Frames (..., 9) of thesis eq. 3.5 for positions (..., 3) mm, previous actions (..., 2)
    and goals (..., 3) mm: the one definition :class:`ReachEnv` and the batched env share."""
    position = workspace.normalise(position_mm)
    offset = workspace.normalise(goal_mm) - position
    distance = np.sqrt(np.sum(offset * offset, axis=-1, keepdims=True))
    direction = np.divide(offset, distance, out=np.zeros_like(offset), where=distance > 1e-12)
    frame = np.concatenate([position, np.asarray(previous_action, dtype=float), direction, distance], axis=-1)
    return np.clip(frame, FRAME_LOW, FRAME_HIGH).astype(np.float32)


def rewards(
    workspace: Workspace,
    position_mm: np.ndarray,
    goal_mm: np.ndarray,
    weights: np.ndarray,
    previous_position_mm: np.ndarray | None = None,
    action: np.ndarray | None = None,
    previous_action: np.ndarray | None = None,
    motion_penalty: float = 0.0,
    action_penalty: float = 0.0,
) -> np.ndarray:
    """Rewards (...) for positions (..., 3): −‖w ∘ (x − x_d)‖ in normalised units, minus the
    optional shaping ``motion_penalty·‖x_k − x_{k−1}‖ + action_penalty·‖a_k − a_{k−1}‖``."""
    difference = workspace.normalise(position_mm) - workspace.normalise(goal_mm)
    reward = -np.linalg.norm(weights * difference, axis=-1)
    if motion_penalty or action_penalty:
        motion = workspace.normalise(position_mm) - workspace.normalise(previous_position_mm)
        reward = reward - motion_penalty * np.linalg.norm(motion, axis=-1)
        reward = reward - action_penalty * np.linalg.norm(np.asarray(action) - previous_action, axis=-1)
    return reward


class ReachEnv(gym.Env):
    """Move the tip of the tendon-driven endoscope to a goal (or along a reference).

    ## Action space

    ``Box(-1, 1, (2,), float32)``, scaled to ±``tendon_limit_mm`` (8 mm):

    | index | action                         | unit            |
    |-------|--------------------------------|-----------------|
    | 0     | displacement of tendon A (D = -A) | × limit mm    |
    | 1     | displacement of tendon B (C = -B) | × limit mm    |

    Finite values outside [-1, 1] are clipped; anything that is not two finite numbers
    (NaN, inf, another shape, not numeric) raises ``ValueError`` and nothing is sent.

    ## Observation space

    ``Box((90,), float32)``: the last ``history`` = 10 frames, newest first
    (``obs.reshape(10, 9)[0]`` is the current frame). Each frame is thesis eq. 3.5 in
    normalised coordinates (0..1 per axis between the extrema reached at ±8 mm):

    | index in frame | observation                                  | range      |
    |----------------|----------------------------------------------|------------|
    | 0-2            | tip position x, y, z (normalised)            | [-2, 3]    |
    | 3-4            | previous action (A, B)                       | [-1, 1]    |
    | 5-7            | unit vector from tip to goal (normalised)    | [-1, 1]    |
    | 8              | distance tip–goal (normalised)               | [0, 5]     |

    At reset the stack is filled with copies of the first frame. Values are clipped to the
    ranges above (the tip can overshoot the static workspace).

    ## Reward

    ``-‖w ∘ (x - x_d)‖`` in normalised units (thesis eq. 3.6), with the task's per-axis
    weights ``w`` (the global plant policy rewards x and z only). Optional shaping
    (``motion_penalty``, ``action_penalty``, off by default) subtracts
    ``motion_penalty·‖x_k - x_{k-1}‖ + action_penalty·‖a_k - a_{k-1}‖``.

    ## Starting state

    The backend is reset to neutral (tension reset on the plant; the model's rest), or to
    the task's start command held for a while (global task).

    An unseeded ``reset()`` keeps the plant's memory, as a bench does: the rest position
    after a tension reset depends on the history (stiction, creep). ``reset(seed=s)`` first
    returns a restorable plant (the twin: ``plant.restorable``) to the state it was built
    in, its tracker generator seeded from (``twin_config`` seed, ``s``), so two
    ``reset(seed=s)`` give bit-identical observations and, under the same actions,
    rollouts (Gymnasium's contract), and a seeded run on the twin repeats from its first
    episode. A bench cannot forget (``restorable`` is False): there a seeded reset only
    re-seeds the env's generator (``np_random``, the global task's draws).

    ## Episode end

    Never terminates; truncated by the env itself after the task's ``episode_steps`` (200 =
    5 s; no ``TimeLimit`` wrapper, whose spec copy fails for a plant holding live
    connections, as the bench over ROS does), and at once when
    the plant's safety layer made a safe stop (the plant was reset: over-tension, a
    non-finite reading, a lost tracker); ``info["safe_stop"]`` then names the reason and
    the observation is the reading that caused the stop, not the reset's.

    ## Info

    ``position_mm``, ``goal_mm``, ``error_mm`` (unweighted distance), ``measured`` (False
    when the position was extrapolated), ``clipped``, ``skipped_readings``,
    ``deadline_missed``, ``safety_interventions``, ``safe_stop`` (None, or why the episode
    was cut).

    ## Arguments

    ``backend`` (:mod:`tdcr.envs.backends`), ``task`` (:mod:`tdcr.envs.tasks`),
    ``history`` (frames stacked, 10), ``motion_penalty``, ``action_penalty``.

    ## Version history

    * v0: initial version. A seeded reset restores the twin (above), as Gymnasium's contract
      asks; the MDP is unchanged.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        backend: Backend,
        task: Task,
        history: int = 10,
        motion_penalty: float = 0.0,
        action_penalty: float = 0.0,
    ) -> None:
        if history < 1:
            raise ValueError(f"history must be >= 1. Got {history}")
        self.backend, self.task, self.history = backend, task, history
        self.motion_penalty, self.action_penalty = motion_penalty, action_penalty
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = spaces.Box(
            np.tile(FRAME_LOW, history), np.tile(FRAME_HIGH, history), dtype=np.float32
        )
        self._frames = np.zeros((history, FRAME), dtype=np.float32)
        self._step = 0
        self._position = np.zeros(3)
        self._action = np.zeros(2)

    # --- observation and reward -----------------------------------------------------------
    def _frame(self, position_mm: np.ndarray, previous_action: np.ndarray, goal_mm: np.ndarray) -> np.ndarray:
        return observation_frames(self.backend.workspace, position_mm, previous_action, goal_mm)

    def _push(self, frame: np.ndarray) -> np.ndarray:
        self._frames[1:] = self._frames[:-1]
        self._frames[0] = frame
        return self._frames.ravel().copy()

    def reward_of(self, position_mm: np.ndarray, goal_mm: np.ndarray) -> float:
        """−‖w ∘ (x − x_d)‖ in normalised units."""
        return float(rewards(self.backend.workspace, position_mm, goal_mm, self.task.reward_weights))

    def _info(self, result: BackendStep, goal_mm: np.ndarray) -> dict[str, Any]:
        return {
            "position_mm": np.array(result.position_mm, dtype=float),
            "goal_mm": np.array(goal_mm, dtype=float),
            "error_mm": float(np.linalg.norm(result.position_mm - goal_mm)),
            "measured": result.measured,
            "clipped": result.clipped,
            "skipped_readings": result.skipped_readings,
            "deadline_missed": result.deadline_missed,
            "safety_interventions": list(result.interventions),
            "safe_stop": result.safe_stop,
        }

    # --- gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.backend.restore_initial_state(seed)
        start = self.task.reset(self.np_random)
        result = self.backend.reset(start)
        self._step = 0
        self._action = np.zeros(2) if start is None else np.asarray(start) / self.backend.tendon_limit_mm
        self._position = result.position_mm
        goal = self.task.goal_mm(0)
        frame = self._frame(result.position_mm, self._action, goal)
        self._frames[:] = frame
        return self._frames.ravel().copy(), self._info(result, goal)

    def step(self, action):
        try:
            action = np.asarray(action, dtype=float).reshape(2)
        except (TypeError, ValueError) as error:
            raise ValueError(f"action must be 2 numbers (A, B) in [-1, 1]. Got {action!r}") from error
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite. Got {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        result = self.backend.step(action * self.backend.tendon_limit_mm)
        self._step += 1
        goal = self.task.goal_mm(self._step)
        reward = self.reward_of(result.position_mm, goal)
        if self.motion_penalty or self.action_penalty:
            workspace = self.backend.workspace
            motion = np.linalg.norm(
                workspace.normalise(result.position_mm) - workspace.normalise(self._position)
            )
            reward -= self.motion_penalty * float(motion) + self.action_penalty * float(
                np.linalg.norm(action - self._action)
            )
        observation = self._push(self._frame(result.position_mm, action, goal))
        self._action, self._position = action, result.position_mm
        # A safe stop reset the plant: the episode ends here (truncated), so no transition
        # spans the reset; the next one starts with reset().
        truncated = result.safe_stop is not None or self._step >= self.task.episode_steps
        return observation, reward, False, truncated, self._info(result, goal)
