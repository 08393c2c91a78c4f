"""The reaching environment (thesis §3.5.1), with a model or plant backend and a task."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tdcr.control.frames import FrameLayout, WidthError, normalise_goal, observation_frames
from tdcr.envs.backends import Backend, BackendStep
from tdcr.envs.tasks import Task
from tdcr.plant.coordinates import Workspace

__all__ = ["ReachEnv", "observation_frames", "rewards"]


def displacement(workspace: Workspace, position_mm: np.ndarray, previous_mm: np.ndarray) -> np.ndarray:
    """Normalised displacement (..., n_outputs) of every tracked coordinate over one step."""
    return workspace.normalise(position_mm) - workspace.normalise(previous_mm)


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
    joint_motion_penalty: float = 0.0,
) -> np.ndarray:
    """Rewards (...) for positions (..., n_outputs) and goals (..., goal_width):
    −‖w ∘ (x − x_d)‖ over the goal's (the tip's) coordinates in normalised units, minus the
    optional shaping ``motion_penalty·‖x_k − x_{k−1}‖ + action_penalty·‖a_k − a_{k−1}‖`` (x:
    the tip) and ``joint_motion_penalty·‖p_k − p_{k−1}‖`` (p: the outputs after the tip's, a
    joint sensor's), every displacement normalised like the position term."""
    width = np.shape(goal_mm)[-1]
    difference = workspace.normalise(position_mm)[..., :width] - normalise_goal(workspace, goal_mm)
    reward = -np.linalg.norm(weights * difference, axis=-1)
    if not (motion_penalty or action_penalty or joint_motion_penalty):
        return reward
    moved = displacement(workspace, position_mm, previous_position_mm)
    if motion_penalty or action_penalty:
        reward = reward - motion_penalty * np.linalg.norm(moved[..., :width], axis=-1)
        reward = reward - action_penalty * np.linalg.norm(np.asarray(action) - previous_action, axis=-1)
    if joint_motion_penalty:
        reward = reward - joint_motion_penalty * np.linalg.norm(moved[..., width:], axis=-1)
    return reward


def check_joint_penalty(layout: FrameLayout, output_names: tuple[str, ...], penalty: float) -> None:
    """Refuse a joint-motion penalty where no output follows the tip's (no second sensor)."""
    if penalty and layout.n_outputs == layout.goal_width:
        names = ", ".join(output_names)
        raise WidthError(f"joint_motion_penalty needs a second sensor: every output ({names}) is the tip's")


def check_goal_width(task: Task, layout: FrameLayout, output_names: tuple[str, ...]) -> None:
    """Refuse a task whose goals (or reward weights) do not have the tip's coordinates."""
    goal = ", ".join(output_names[: layout.goal_width])
    for what, values in (("goal", task.goal_mm(0)), ("reward weights", task.reward_weights)):
        if np.ndim(values) != 1 or len(values) != layout.goal_width:
            raise WidthError(
                f"the task's {what} has shape {np.shape(values)}; a goal is the tip's "
                f"{layout.goal_width} coordinates ({goal})"
            )


class ReachEnv(gym.Env):
    """Move the tip of a tendon-driven robot to a goal (or along a reference).

    Every width comes from the backend's channels (:attr:`channels`: the plant's or the
    model's): ``n_u`` motors, ``n_y`` tracked coordinates, of which the leading
    ``goal_width`` are the tip's (the endoscope: motors A, B; tip x, y, z; goal x, y, z).

    ## Action space

    ``Box(-1, 1, (n_u,), float32)``, scaled to ±``tendon_limit_mm`` (8 mm); the endoscope's:

    | index | action                            | unit        |
    |-------|-----------------------------------|-------------|
    | 0     | displacement of tendon A (D = -A) | × limit mm  |
    | 1     | displacement of tendon B (C = -B) | × limit mm  |

    Finite values outside [-1, 1] are clipped; anything that is not ``n_u`` finite numbers
    (NaN, inf, another shape, not numeric) raises ``ValueError`` and nothing is sent.

    ## Observation space

    ``Box((history · size,), float32)``: the last ``history`` = 10 frames, newest first
    (``obs.reshape(history, size)[0]`` is the current frame). Each frame is thesis eq. 3.5
    in normalised coordinates (0..1 per axis between the extrema reached at ±8 mm), laid
    out by :class:`tdcr.control.frames.FrameLayout` (:attr:`layout`; size ``n_y + n_u +
    goal_width + 1``, the endoscope's 9, observation 90):

    | part of the frame  | observation                                  | range      |
    |--------------------|----------------------------------------------|------------|
    | n_y values         | tracked positions (tip x, y, z first)        | [-2, 3]    |
    | n_u values         | previous action                              | [-1, 1]    |
    | goal_width values  | unit vector from tip to goal (normalised)    | [-1, 1]    |
    | 1 value            | distance tip–goal (normalised)               | [0, 5]     |

    At reset the stack is filled with copies of the first frame. Values are clipped to the
    ranges above (the tip can overshoot the static workspace).

    ## Reward

    ``-‖w ∘ (x - x_d)‖`` over the goal's coordinates in normalised units (thesis eq. 3.6),
    with the task's per-axis weights ``w`` (the global plant policy rewards x and z only).
    Optional shaping (``motion_penalty``, ``action_penalty``, off by default) subtracts
    ``motion_penalty·‖x_k - x_{k-1}‖ + action_penalty·‖a_k - a_{k-1}‖`` (x: the tip), and
    on a robot with a second sensor (outputs after the tip's) ``joint_motion_penalty·
    ‖p_k - p_{k-1}‖`` of that sensor's normalised coordinates p (thesis §6.1: "a penalty
    for joint motion, which would prevent the first link from moving unnecessarily").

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

    ``backend`` (:mod:`tdcr.envs.backends`), ``task`` (:mod:`tdcr.envs.tasks`; its goals
    have ``goal_width`` coordinates), ``history`` (frames stacked, 10), ``motion_penalty``,
    ``action_penalty``, ``joint_motion_penalty`` (per normalised unit of the joint sensor's
    displacement per step; refused without a second sensor).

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
        joint_motion_penalty: float = 0.0,
    ) -> None:
        if history < 1:
            raise ValueError(f"history must be >= 1. Got {history}")
        self.backend, self.task, self.history = backend, task, history
        self.channels = backend.channels
        """The backend's commands, tendons and outputs (every width of the env)."""
        self.layout = FrameLayout.of(self.channels)
        check_joint_penalty(self.layout, self.channels.output_names, joint_motion_penalty)
        check_goal_width(task, self.layout, self.channels.output_names)
        self.motion_penalty, self.action_penalty = motion_penalty, action_penalty
        self.joint_motion_penalty = joint_motion_penalty
        layout = self.layout
        self.action_space = spaces.Box(-1.0, 1.0, (layout.n_commands,), dtype=np.float32)
        self.observation_space = spaces.Box(
            np.tile(layout.low, history), np.tile(layout.high, history), dtype=np.float32
        )
        self._frames = np.zeros((history, layout.size), dtype=np.float32)
        self._step = 0
        self._position = np.zeros(layout.n_outputs)
        self._action = np.zeros(layout.n_commands)

    # --- observation and reward -----------------------------------------------------------
    def _frame(self, position_mm: np.ndarray, previous_action: np.ndarray, goal_mm: np.ndarray) -> np.ndarray:
        return observation_frames(self.backend.workspace, position_mm, previous_action, goal_mm)

    def _push(self, frame: np.ndarray) -> np.ndarray:
        self._frames[1:] = self._frames[:-1]
        self._frames[0] = frame
        return self._frames.ravel().copy()

    def reward_of(self, position_mm: np.ndarray, goal_mm: np.ndarray) -> float:
        """−‖w ∘ (x − x_d)‖ over the goal's coordinates in normalised units."""
        return float(rewards(self.backend.workspace, position_mm, goal_mm, self.task.reward_weights))

    def _shaping(self, moved: np.ndarray, action: np.ndarray) -> float:
        """The optional penalties of a step whose normalised displacement is ``moved``."""
        width, penalty = self.layout.goal_width, 0.0
        if self.motion_penalty or self.action_penalty:
            penalty = self.motion_penalty * float(
                np.linalg.norm(moved[:width])
            ) + self.action_penalty * float(np.linalg.norm(action - self._action))
        if self.joint_motion_penalty:
            penalty += self.joint_motion_penalty * float(np.linalg.norm(moved[width:]))
        return penalty

    def _info(self, result: BackendStep, goal_mm: np.ndarray) -> dict[str, Any]:
        return {
            "position_mm": np.array(result.position_mm, dtype=float),
            "goal_mm": np.array(goal_mm, dtype=float),
            "error_mm": float(np.linalg.norm(result.position_mm[: self.layout.goal_width] - goal_mm)),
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
        neutral = np.zeros(self.layout.n_commands)
        self._action = neutral if start is None else np.asarray(start) / self.backend.tendon_limit_mm
        self._position = result.position_mm
        goal = self.task.goal_mm(0)
        frame = self._frame(result.position_mm, self._action, goal)
        self._frames[:] = frame
        return self._frames.ravel().copy(), self._info(result, goal)

    def step(self, action):
        n_u = self.layout.n_commands
        try:
            action = np.asarray(action, dtype=float).reshape(n_u)
        except (TypeError, ValueError) as error:
            names = ", ".join(self.channels.command_names)
            raise ValueError(f"action must be {n_u} numbers ({names}) in [-1, 1]. Got {action!r}") from error
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite. Got {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        result = self.backend.step(action * self.backend.tendon_limit_mm)
        self._step += 1
        goal = self.task.goal_mm(self._step)
        reward = self.reward_of(result.position_mm, goal)
        if self.motion_penalty or self.action_penalty or self.joint_motion_penalty:
            reward -= self._shaping(
                displacement(self.backend.workspace, result.position_mm, self._position), action
            )
        observation = self._push(self._frame(result.position_mm, action, goal))
        self._action, self._position = action, result.position_mm
        # A safe stop reset the plant: the episode ends here (truncated), so no transition
        # spans the reset; the next one starts with reset().
        truncated = result.safe_stop is not None or self._step >= self.task.episode_steps
        return observation, reward, False, truncated, self._info(result, goal)
