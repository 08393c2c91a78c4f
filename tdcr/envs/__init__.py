"""Stage 4, environments: a Gymnasium env over a model or plant backend, tasks and evaluation.

``gymnasium.make("tdcr/Reach-v0", backend=..., task=...)`` (registered by ``import tdcr``)
gives the env, truncated after the task's ``episode_steps``; backend and task may be objects
or plain data (:mod:`tdcr.envs.registration`).

May import: plant, sysid, experts, control.
"""

from tdcr import ENV_ID
from tdcr.envs.backends import (
    Backend,
    BackendStep,
    NarxBackend,
    PlantBackend,
    RandomisedNarxBackend,
    TrackerLostError,
)
from tdcr.envs.reach import ReachEnv
from tdcr.envs.tasks import GlobalTask, LocalTask, Task, TrackTask
from tdcr.plant.coordinates import Workspace

__all__ = [
    "ENV_ID",
    "Backend",
    "BackendStep",
    "GlobalTask",
    "LocalTask",
    "NarxBackend",
    "PlantBackend",
    "RandomisedNarxBackend",
    "ReachEnv",
    "Task",
    "TrackTask",
    "TrackerLostError",
    "Workspace",
]
