"""A policy file's closed loop on the evaluation protocol (thesis §4.4): ``tdcr evaluate``
on a run spec, and a student's rollouts on the model and on the plant (fig. 4.8), both through
:mod:`tdcr.policies.protocol`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.envs.evaluation import (
    STEPS_PER_GOAL,
    Reference,
    plot_rollout,
)
from tdcr.plant.factory import PlantConfig
from tdcr.policies.policy_file import PolicyFile, check_controller, load_controller
from tdcr.policies.protocol import protocol_reference, protocol_rollouts, run_on_protocol
from tdcr.policies.setup import RunSpec, assemble


def student_rollouts(
    student_path: Path, model_path: Path, folder: Path, plant_config: PlantConfig | None
) -> dict:
    """The student closed loop on the 12-goal step reference of the evaluation protocol, on the
    model and (with a ``plant_config``) on the plant behind the safety layer: metrics and a
    plot (``student_<backend>.png``) of each."""
    policy = PolicyFile(student_path)
    twins = {"model": {}} | ({"plant": plant_config.to_dict()} if plant_config is not None else {})
    results = {}
    for backend, twin in twins.items():
        spec = RunSpec(backend=backend, model_path=str(model_path), twin_config=twin, task="global")
        runs = protocol_rollouts(
            lambda _b: policy,
            spec,
            "Student",
            folder,
            lambda _kind, b=backend: f"student_{b}",
            references=("step",),
        )
        results[backend] = runs["step"]
    return results


def evaluate_policy(policy_path: Path, spec: RunSpec, reference: Reference, out: Path) -> dict:
    """``tdcr evaluate``: ``policy_path`` (a policy file, or an MPC controller file of
    ``tdcr mpc export``) deterministically on ``spec`` (the local goal held, or
    the global ``reference``): metrics (mm), ``rollout.png`` and ``rollout.npz`` in ``out``."""
    policy = load_controller(policy_path)
    assembled = assemble(spec)
    check_controller(policy, assembled.env, str(policy_path))
    if spec.task == "local":
        target = np.tile(assembled.description["goal_mm"], (STEPS_PER_GOAL, 1))
    else:
        target = protocol_reference(assembled, reference)
    result = run_on_protocol(policy, assembled, target)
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
