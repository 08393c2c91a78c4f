"""The named experiments of ``tdcr study``: the sample-complexity study (thesis fig. 4.13),
the local and the global plant policy (§4.4, reward on x and z), each with the thesis's
defaults, and the hour-long hysteresis hold of the twin (fig. 4.1)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from tdcr.experiments.study import StudyConfig
from tdcr.plant import TwinConfig
from tdcr.plant.characterise import creep_experiment
from tdcr.plant.factory import PlantConfig
from tdcr.plant.figures import plot_creep
from tdcr.policies.setup import RunSpec

STUDIES = ("sample-complexity", "local", "global")
"""The named studies that train agents (``hysteresis`` is a plant experiment)."""


def named_study_config(
    name: str,
    plant_config: PlantConfig,
    arms: dict[str, Any],
    seeds: int | None = None,
    episodes: int | None = None,
    evaluations: int | None = None,
    eval_early: float = 2.0,
) -> StudyConfig:
    """The study ``name`` on the plant: a None count takes the study's default (seeds 5 for
    sample-complexity, else 1; episodes 300 for sample-complexity, else 500; evaluations 20
    for global, else 13)."""
    if name not in STUDIES:
        raise ValueError(f"study must be one of {list(STUDIES)}. Got {name!r}")
    spec = RunSpec(backend="plant", task="local", twin_config=plant_config.to_dict())
    if name == "global":
        spec = replace(spec, task="global", reward_axes="xz")
    thesis = name == "sample-complexity"
    return StudyConfig(
        arms=arms,
        seeds=seeds or (5 if thesis else 1),
        episodes=episodes or (300 if thesis else 500),
        evaluations=evaluations or (20 if name == "global" else 13),
        eval_early=eval_early,
        spec=spec,
    )


def run_hysteresis(config: TwinConfig, folder: Path) -> dict[str, Any]:
    """The twin's rest position before and after an hour in a bent pose: metrics and
    ``hysteresis.png`` in ``folder``."""
    result = creep_experiment(config)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return {**result.metrics(), "plot": str(plot_creep(result, folder / "hysteresis.png"))}
