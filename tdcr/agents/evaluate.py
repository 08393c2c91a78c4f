"""A policy file's closed loop on the evaluation protocol (thesis §4.4): a student's
rollouts on the model and on the plant (fig. 4.8)."""

from __future__ import annotations

from pathlib import Path

from tdcr.agents.policy_file import PolicyFile
from tdcr.envs import NarxBackend, PlantBackend
from tdcr.envs.evaluation import evaluation_goals, plot_rollout, rollout, step_reference
from tdcr.experts.trajectories import ExpertSet
from tdcr.plant.factory import PlantConfig, build_plant
from tdcr.plant.safety import SafePlant
from tdcr.sysid.narx import NarxModel


def student_rollouts(
    student_path: Path, model_path: Path, experts: ExpertSet, folder: Path, plant_config: PlantConfig | None
) -> dict:
    """The student closed loop on the 12-goal step reference, on the model and (with a
    ``plant_config``) on the plant behind the safety layer: metrics and a plot of each."""
    policy = PolicyFile(student_path)
    reference = step_reference(evaluation_goals(experts.points_mm))
    backends = {"model": NarxBackend(NarxModel.load(model_path))}
    if plant_config is not None:
        backends["plant"] = PlantBackend(SafePlant(build_plant(plant_config)))
    results = {}
    for name, backend in backends.items():
        result = rollout(policy, backend, reference)
        plot = plot_rollout(result, folder / f"student_{name}.png", f"Student on the {name}")
        results[name] = {**result.metrics(), "plot": str(plot)}
    return results
