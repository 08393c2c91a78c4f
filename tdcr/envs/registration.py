"""``gymnasium.make("tdcr/Reach-v0", ...)``: the reaching env from an id and plain data.

``import tdcr`` registers the id (:data:`tdcr.ENV_ID`), so tools that build envs from an
id and JSON/YAML keyword arguments (RL Zoo, a plain SB3 script, ``--gym-packages tdcr``)
can use it. :func:`make_reach` is the entry point; every argument has a default:

* ``backend``: ``"plant"`` (the built-in MuJoCo twin behind the safety layer; default),
  ``"model"`` (a NARX model file, ``model=PATH``), or a :class:`~tdcr.envs.backends.Backend`.
* ``task``: ``"local"`` (default; from neutral to ``goal``, by default where the backend
  settles holding tendon command ``DEFAULT_LOCAL_COMMAND_MM`` = (4, 4) mm), ``"global"``
  (start and goal drawn from the settled points of a ``grid`` × ``grid`` command grid over
  ± ``grid_extent`` of the tendon limit), ``"track"`` (the skew-sine reference through the
  12 evaluation goals), or a :class:`~tdcr.envs.tasks.Task`.
* ``goal``: local goal x, y, z (mm); ``twin_config``: a plant config, i.e. a dict of
  ``TwinConfig`` fields (or ``{"kind": "bench", ...}`` for the bench over ROS) or the path of
  a JSON file of them; ``invalid_mode``, ``reward_axes``, ``grid``, ``grid_extent``,
  and the :class:`~tdcr.envs.reach.ReachEnv` arguments ``history``, ``motion_penalty``,
  ``action_penalty``.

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
from tdcr.plant.factory import PlantChoice, build_plant, plant_config_from
from tdcr.sysid.narx import NarxModel

DEFAULT_LOCAL_COMMAND_MM = (4.0, 4.0)
"""Default local goal: where the backend settles at this command (a reachable point)."""


def settled_position(backend: Backend, command_mm) -> np.ndarray:
    """Where the backend comes to rest holding ``command_mm``."""
    return backend.reset(np.asarray(command_mm, dtype=float)).position_mm


def grid_points(backend: Backend, grid: int, extent: float) -> tuple[np.ndarray, np.ndarray]:
    """Commands of a ``grid`` × ``grid`` grid over ± ``extent`` of the tendon limit and the
    positions the backend settles at (measured now)."""
    commands = command_grid(grid, extent, backend.tendon_limit_mm)
    return commands, np.array([settled_position(backend, c) for c in commands])


def reward_weights(axes: str) -> np.ndarray:
    """Per-axis reward weights from the rewarded axes, e.g. ``"xz"`` → (1, 0, 1)."""
    if not isinstance(axes, str) or not axes or set(axes) - set("xyz"):
        raise TdcrError(f"reward_axes must be letters of 'xyz'. Got {axes!r}")
    return np.array([1.0 if axis in axes else 0.0 for axis in "xyz"])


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
        target = settled_position(fixed, DEFAULT_LOCAL_COMMAND_MM) if goal is None else goal
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise TdcrError(f"goal must be 3 finite numbers x, y, z (mm). Got {goal!r}")
        return LocalTask(target, reward_weights=weights)
    if task not in ("global", "track"):
        raise TdcrError(f"task must be 'local', 'global', 'track' or a Task. Got {task!r}")
    commands, positions = grid_points(fixed, grid, grid_extent)
    if task == "global":
        return GlobalTask(commands, positions, reward_weights=weights)
    reference = skew_sine_reference(evaluation_goals(positions), settled_position(fixed, (0.0, 0.0)))
    return TrackTask(reference, reward_weights=weights)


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
) -> gym.Env:
    """The reaching env from plain data (see the module docstring), truncated after the
    task's ``episode_steps``."""
    dynamics = backend_from(backend, model, twin_config, invalid_mode)
    chosen = task_from(task, dynamics, goal, reward_weights(reward_axes), grid, grid_extent)
    return ReachEnv(dynamics, chosen, history, motion_penalty, action_penalty)
