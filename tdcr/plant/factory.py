"""One place that turns a plant config into a plant: the MuJoCo twin or the bench over ROS.

A plant config is a :class:`TwinConfig` or a :class:`BenchConfig`. In JSON (``--config
FILE``, ``RunSpec.twin_config``) a bench is an object with ``"kind": "bench"``; anything
else (``"kind": "twin"`` or no ``kind``) is a twin config.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tdcr.plant.bench_config import BenchConfig
from tdcr.plant.config import ConfigError, TwinConfig
from tdcr.plant.interface import Plant

PlantConfig = TwinConfig | BenchConfig
"""What :func:`build_plant` accepts."""


def plant_config_from_dict(data: Mapping[str, Any], source: str = "plant config") -> PlantConfig:
    """A twin or bench config from its JSON object (see the module docstring)."""
    kind = data.get("kind", "twin")
    if kind == "bench":
        return BenchConfig.from_dict(data, source)
    if kind != "twin":
        raise ConfigError(f"{source}: kind must be 'twin' or 'bench'. Got {kind!r}")
    return TwinConfig.from_dict({key: value for key, value in data.items() if key != "kind"}, source)


def load_plant_config(path: Path) -> PlantConfig:
    """Read a twin or bench config from a JSON file."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ConfigError(f"{path}: cannot read a JSON plant config ({error})") from error
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object of twin or bench parameters")
    return plant_config_from_dict(data, source=str(path))


def build_plant(config: PlantConfig) -> Plant:
    """The plant a config describes (the bench connects to its ROS master here)."""
    if isinstance(config, BenchConfig):
        from tdcr.plant.bench import BenchPlant

        return BenchPlant(config)
    from tdcr.plant.twin import MujocoTwin

    return MujocoTwin(config)
