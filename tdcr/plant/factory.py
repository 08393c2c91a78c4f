"""One place that turns a user's plant choice into a plant config, and a plant config into a
plant: the MuJoCo twin or the bench over ROS.

A plant config is a :class:`TwinConfig` or a :class:`BenchConfig`. A user chooses one as a
config object, a JSON object of its fields (``RunSpec.twin_config``, ``make_reach(twin_config=...)``),
the path of a JSON file of them (``--config FILE``), or nothing (the default twin):
:func:`plant_config_from` reads all four, :func:`twin_config_from` for the commands that run
the twin only. In JSON a bench is an object with ``"kind": "bench"``; anything else
(``"kind": "twin"`` or no ``kind``) is a twin config.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tdcr.errors import TdcrError, about_file
from tdcr.io import load_json_object
from tdcr.plant.bench_config import BenchConfig
from tdcr.plant.config import ConfigError, TwinConfig
from tdcr.plant.interface import Channels, Plant

PlantConfig = TwinConfig | BenchConfig
"""What :func:`build_plant` accepts."""
PlantChoice = PlantConfig | Mapping[str, Any] | str | Path | None
"""What a user may give for a plant config (see the module docstring)."""


def plant_config_from_dict(data: Mapping[str, Any], source: str = "plant config") -> PlantConfig:
    """A twin or bench config from its JSON object (see the module docstring)."""
    kind = data.get("kind", "twin")
    if kind == "bench":
        return BenchConfig.from_dict(data, source)
    if kind != "twin":
        raise ConfigError(f"{source}: kind must be 'twin' or 'bench'. Got {kind!r}")
    return TwinConfig.from_dict({key: value for key, value in data.items() if key != "kind"}, source)


def load_plant_config(path: Path) -> PlantConfig:
    """Read a twin or bench config from a JSON file; every error names the file."""
    data = load_json_object(path)
    with about_file(path):
        try:
            return plant_config_from_dict(data, source=str(path))
        except TdcrError:
            raise
        except (TypeError, ValueError, AttributeError) as error:  # a value of the wrong kind in a field
            raise ConfigError(f"{path}: {error}") from None


def plant_config_from(choice: PlantChoice = None, seed: int | None = None) -> PlantConfig:
    """The plant config a user chose (see the module docstring), with ``seed`` overriding its
    seed when given."""
    if choice is None:
        config: PlantConfig = TwinConfig()
    elif isinstance(choice, TwinConfig | BenchConfig):
        config = choice
    elif isinstance(choice, Mapping):
        config = plant_config_from_dict(choice, source="twin_config")
    elif isinstance(choice, str | Path):
        config = load_plant_config(Path(choice))
    else:
        raise ConfigError(
            "a plant config is a TwinConfig, a BenchConfig, a dict of their fields or a JSON file's path. "
            f"Got {type(choice).__name__}"
        )
    if seed is not None:
        config = type(config).from_dict({**config.to_dict(), "seed": seed})
    return config


def twin_config_from(
    choice: PlantChoice = None, seed: int | None = None, needs: str = "this command studies the MuJoCo twin"
) -> TwinConfig:
    """:func:`plant_config_from` for work that runs the twin only (``needs`` says which, for
    the message): a bench config is refused."""
    config = plant_config_from(choice, seed)
    if not isinstance(config, TwinConfig):
        raise ConfigError(
            f"{choice if isinstance(choice, str | Path) else 'plant config'}: {needs}, not a bench config; "
            'give a twin config (no "kind", or "kind": "twin")'
        )
    return config


def build_plant(config: PlantConfig) -> Plant:
    """The plant a config describes (the bench connects to its ROS master here)."""
    if isinstance(config, BenchConfig):
        from tdcr.plant.bench import BenchPlant

        return BenchPlant(config)
    from tdcr.plant.twin import MujocoTwin

    return MujocoTwin(config)


def plant_channels(config: PlantConfig) -> Channels:
    """The channels of the plant ``config`` describes, without building it (a bench would
    connect): a twin's from its sections, a bench's from its pairs."""
    if isinstance(config, BenchConfig):
        return config.channels
    from tdcr.plant.sections import twin_channels

    return twin_channels(config)
