"""A policy file's closed loop on the evaluation protocol (thesis §4.4): ``tdcr evaluate``
on a run spec, and a student's rollouts on the model and on the plant (fig. 4.8)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.envs import NarxBackend, PlantBackend
from tdcr.envs.evaluation import (
    STEPS_PER_GOAL,
    Reference,
    evaluation_goals,
    global_reference,
    plot_rollout,
    rollout,
    step_reference,
)
from tdcr.experts.trajectories import ExpertSet
from tdcr.plant.factory import PlantConfig, build_plant
from tdcr.plant.safety import SafePlant
from tdcr.policies.policy_file import PolicyFile, check_controller, load_controller
from tdcr.policies.setup import RunSpec, assemble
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


def evaluate_policy(policy_path: Path, spec: RunSpec, reference: Reference, out: Path) -> dict:
    """``tdcr evaluate``: ``policy_path`` (a policy file, or an MPC controller file of
    ``tdcr mpc export``) deterministically on ``spec`` (the local goal held, or
    the global ``reference``): metrics (mm), ``rollout.png`` and ``rollout.npz`` in ``out``."""
    policy = load_controller(policy_path)
    assembled = assemble(spec)
    check_controller(policy, assembled.env, str(policy_path))
    description = assembled.description
    if spec.task == "local":
        target = np.tile(description["goal_mm"], (STEPS_PER_GOAL, 1))
    else:
        goals = np.array(description["evaluation_goals_mm"])
        target = global_reference(reference, goals, assembled.backend.reset(None).position_mm)
    result = rollout(policy, assembled.backend, target, spec.reward_weights, steps_per_goal=STEPS_PER_GOAL)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"{Path(policy_path).name} on the {spec.backend} ({reference})"
    plot = plot_rollout(result, out / "rollout.png", title)
    np.savez(
        out / "rollout.npz",
        reference_mm=result.reference_mm,
        positions_mm=result.positions_mm,
        actions=result.actions,
        rewards=result.rewards,
    )
    return {"policy": str(policy_path), **result.metrics(), "plot": str(plot)}
