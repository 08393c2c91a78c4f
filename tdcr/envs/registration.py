"""``gymnasium.make("tdcr/Reach-v0", ...)``: the reaching env from an id and plain data.

``import tdcr`` registers the id (:data:`tdcr.ENV_ID`), so tools that build envs from an
id and JSON/YAML keyword arguments (RL Zoo, a plain SB3 script, ``--gym-packages tdcr``)
can use it. :func:`make_reach` is the entry point; every argument has a default:

* ``backend``: ``"plant"`` (the built-in MuJoCo twin behind the safety layer; default),
  ``"model"`` (a NARX model file, ``model=PATH``), or a :class:`~tdcr.envs.backends.Backend`.
* ``task``: ``"local"`` (default; from neutral to ``goal``, by default where the backend's
  tip settles holding ``DEFAULT_LOCAL_COMMAND_MM`` = 4 mm on every motor), ``"global"``
  (start and goal drawn from the settled points of a ``grid`` × ``grid`` command grid over
  ± ``grid_extent`` of the tendon limit), ``"track"`` (the skew-sine reference through the
  12 evaluation goals), or a :class:`~tdcr.envs.tasks.Task`.
* ``goal``: local goal, one value per coordinate of the tip (the endoscope's x, y, z; mm);
  ``reward_axes``: the goal coordinates rewarded, by the backend's output names (the
  endoscope's ``"xyz"``, ``"xz"``; names of more than one letter comma-separated, ``"y1,y3"``);
  ``twin_config``: a plant config, i.e. a dict of
  ``TwinConfig`` fields (or ``{"kind": "bench", ...}`` for the bench over ROS) or the path of
  a JSON file of them; ``invalid_mode``, ``grid``, ``grid_extent``, and the
  :class:`~tdcr.envs.reach.ReachEnv` arguments ``history``, ``motion_penalty``,
  ``action_penalty``, ``joint_motion_penalty``.

The env is truncated after the task's ``episode_steps`` (200 for local and global, the
reference's length for track) by :class:`~tdcr.envs.reach.ReachEnv` itself; it never terminates.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

from tdcr.envs.backends import Backend, NarxBackend, PlantBackend
from tdcr.envs.evaluation import evaluation_goals, skew_sine_reference
from tdcr.envs.reach import ReachEnv
from tdcr.envs.tasks import GlobalTask, LocalTask, Task, TrackTask
from tdcr.errors import TdcrError
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS, command_grid
from tdcr.plant import Channels
from tdcr.plant.factory import PlantChoice, build_plant, plant_config_from
from tdcr.sysid.narx import NarxModel

DEFAULT_LOCAL_COMMAND_MM = 4.0
"""Default local goal: where the backend's tip settles at this command on every motor (mm; a
reachable point)."""


def settled_position(backend: Backend, command_mm) -> np.ndarray:
    """Where the backend comes to rest holding ``command_mm``: every tracked coordinate."""
    return backend.reset(np.asarray(command_mm, dtype=float)).position_mm


def tip_of(backend: Backend, positions_mm: np.ndarray) -> np.ndarray:
    """The goal coordinates (the tip's) of positions (..., n_outputs) on ``backend``."""
    return np.asarray(positions_mm)[..., : backend.channels.goal_width]


def neutral_command(backend: Backend) -> np.ndarray:
    """0 mm on every motor of ``backend``."""
    return np.zeros(backend.channels.n_commands)


def default_local_command(backend: Backend) -> np.ndarray:
    """:data:`DEFAULT_LOCAL_COMMAND_MM` on every motor of ``backend``."""
    return np.full(backend.channels.n_commands, DEFAULT_LOCAL_COMMAND_MM)


def grid_points(backend: Backend, grid: int, extent: float) -> tuple[np.ndarray, np.ndarray]:
    """Commands of a ``grid`` points per motor grid over ± ``extent`` of the tendon limit and
    the positions (every tracked coordinate) the backend settles at (measured now)."""
    commands = command_grid(grid, extent, backend.tendon_limit_mm, backend.channels.n_commands)
    return commands, np.array([settled_position(backend, c) for c in commands])


def axis_names(axes: str, goal_names: tuple[str, ...]) -> tuple[str, ...]:
    """The goal coordinates ``axes`` names: for goal names of one letter each (the endoscope's
    x, y, z) their letters run together (``"xz"``), else names separated by commas (``"y1,y3"``)."""
    return tuple(axes) if _letters(goal_names) else tuple(name.strip() for name in axes.split(","))


def _letters(names: tuple[str, ...]) -> bool:
    return all(len(name) == 1 for name in names)


def reward_weights(axes: str, channels: Channels) -> np.ndarray:
    """Per-coordinate reward weights of the goal from the rewarded axes, e.g. ``"xz"`` → (1, 0, 1)
    on the endoscope (goal x, y, z)."""
    goal = channels.output_names[: channels.goal_width]
    names = axis_names(axes, goal) if isinstance(axes, str) else ()
    if not names or set(names) - set(goal):
        spelled = (
            f"letters of {''.join(goal)!r}" if _letters(goal) else f"names of {list(goal)}, comma-separated"
        )
        raise TdcrError(f"reward_axes must be {spelled} (the goal's coordinates). Got {axes!r}")
    return np.array([1.0 if name in names else 0.0 for name in goal])


def backend_from(
    backend: Backend | str,
    model: str | Path | None,
    twin_config: PlantChoice,
    invalid_mode: str,
) -> Backend:
    """The backend object for a ``backend`` name (or the object itself)."""
    if isinstance(backend, Backend):
        return backend
    if backend == "model":
        if model is None:
            raise TdcrError("backend='model' needs model=PATH (a NARX model file from `tdcr sysid identify`)")
        return NarxBackend(NarxModel.load(Path(model)))
    if backend == "plant":
        return PlantBackend(build_plant(plant_config_from(twin_config)), invalid_mode=invalid_mode)
    raise TdcrError(f"backend must be 'model', 'plant' or a Backend. Got {backend!r}")


def task_from(
    task: Task | str,
    backend: Backend,
    goal: Sequence[float] | None,
    weights: np.ndarray,
    grid: int,
    grid_extent: float,
) -> Task:
    """The task object for a ``task`` name (or the object itself) on ``backend``."""
    if isinstance(task, Task):
        return task
    fixed = backend.nominal
    if task == "local":
        target = (
            tip_of(fixed, settled_position(fixed, default_local_command(fixed))) if goal is None else goal
        )
        return LocalTask(check_goal(target, fixed.channels, "goal"), reward_weights=weights)
    if task not in ("global", "track"):
        raise TdcrError(f"task must be 'local', 'global', 'track' or a Task. Got {task!r}")
    commands, positions = grid_points(fixed, grid, grid_extent)
    goals = tip_of(fixed, positions)
    if task == "global":
        return GlobalTask(commands, goals, reward_weights=weights)
    neutral = tip_of(fixed, settled_position(fixed, neutral_command(fixed)))
    return TrackTask(skew_sine_reference(evaluation_goals(goals), neutral), reward_weights=weights)


def check_goal(goal, channels: Channels, name: str) -> np.ndarray:
    """``goal`` as a float array of the tip's coordinates; anything else is refused, naming ``name``."""
    width, names = channels.goal_width, ", ".join(channels.output_names[: channels.goal_width])
    try:
        target = np.asarray(goal, dtype=float)
    except (TypeError, ValueError):
        target = np.full(0, np.nan)
    if target.shape != (width,) or not np.all(np.isfinite(target)):
        raise TdcrError(f"{name} must be {width} finite numbers {names} (mm). Got {goal!r}")
    return target


def make_reach(
    backend: Backend | str = "plant",
    task: Task | str = "local",
    *,
    model: str | Path | None = None,
    goal: Sequence[float] | None = None,
    twin_config: PlantChoice = None,
    invalid_mode: str = "extrapolate",
    reward_axes: str = "xyz",
    grid: int = GRID_POINTS,
    grid_extent: float = GRID_EXTENT,
    history: int = 10,
    motion_penalty: float = 0.0,
    action_penalty: float = 0.0,
    joint_motion_penalty: float = 0.0,
) -> gym.Env:
    """The reaching env from plain data (see the module docstring), truncated after the
    task's ``episode_steps``."""
    dynamics = backend_from(backend, model, twin_config, invalid_mode)
    weights = reward_weights(reward_axes, dynamics.channels)
    chosen = task_from(task, dynamics, goal, weights, grid, grid_extent)
    return ReachEnv(dynamics, chosen, history, motion_penalty, action_penalty, joint_motion_penalty)
