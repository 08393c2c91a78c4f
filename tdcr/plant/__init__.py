"""Stage 0, the plant: the robot interface and its MuJoCo twin (no Gymnasium, no rewards).

May import: no other stage (the shared helpers of ``tdcr`` only).
"""

from tdcr.plant.config import ConfigError, TrackerConfig, TwinConfig
from tdcr.plant.interface import (
    TENDON_NAMES,
    InvalidCommandError,
    Plant,
    PlantDivergenceError,
    PlantError,
    PlantLimits,
    PlantNotReadyError,
    Reading,
    SensorFaultError,
)
from tdcr.plant.twin import MujocoTwin, measure_workspace

__all__ = [
    "TENDON_NAMES",
    "ConfigError",
    "InvalidCommandError",
    "MujocoTwin",
    "Plant",
    "PlantDivergenceError",
    "PlantError",
    "PlantLimits",
    "PlantNotReadyError",
    "Reading",
    "SensorFaultError",
    "TrackerConfig",
    "TwinConfig",
    "measure_workspace",
]
