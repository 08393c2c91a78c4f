"""Stage 0, the plant: the robot interface and its MuJoCo twin (no Gymnasium, no rewards).

May import: no other stage (the shared helpers of ``tdcr`` only).
"""

from tdcr.plant.config import ConfigError, SectionConfig, TrackerConfig, TwinConfig
from tdcr.plant.interface import (
    TENDON_NAMES,
    Channel,
    Channels,
    InvalidCommandError,
    Plant,
    PlantDivergenceError,
    PlantError,
    PlantLimits,
    PlantNotReadyError,
    Reading,
    SensorFaultError,
    endoscope_channels,
)
from tdcr.plant.sections import twin_channels
from tdcr.plant.twin import MujocoTwin, measure_workspace

__all__ = [
    "TENDON_NAMES",
    "Channel",
    "Channels",
    "ConfigError",
    "InvalidCommandError",
    "MujocoTwin",
    "Plant",
    "PlantDivergenceError",
    "PlantError",
    "PlantLimits",
    "PlantNotReadyError",
    "Reading",
    "SectionConfig",
    "SensorFaultError",
    "TrackerConfig",
    "TwinConfig",
    "endoscope_channels",
    "measure_workspace",
    "twin_channels",
]
