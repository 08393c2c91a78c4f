"""Stage 3, environments: a Gymnasium env over a model or plant backend, tasks and evaluation.

``gymnasium.make("tdcr/Reach-v0", backend=..., task=...)`` gives the env with the
200-step time limit (truncation).
"""

from gymnasium.envs.registration import register, registry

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

ENV_ID = "tdcr/Reach-v0"
if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="tdcr.envs.reach:ReachEnv", max_episode_steps=200)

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
