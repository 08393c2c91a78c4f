"""Behaviour-cloned students for many seeds (thesis §3.4.2): the experts replayed once into
``demos.parquet``, one student per seed, the first one plotted and evaluated."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tdcr.control.frames import FrameLayout
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.experts.trajectories import ExpertSet, goal_points
from tdcr.imitation.clone import CloneConfig, clone, plot_clone_curve, save_student
from tdcr.imitation.expert_replay import replay_experts
from tdcr.io import write_json_atomic
from tdcr.plant.factory import PlantConfig
from tdcr.policies.evaluate import student_rollouts
from tdcr.sac.config import SacConfig
from tdcr.sysid.narx import NarxModel


@dataclass
class CloneRun:
    """What :func:`clone_students` produced."""

    demos_path: Path
    transitions: int
    students: dict[int, Path]
    summaries: dict[int, dict]
    curve: Path
    """Learning curve of the first seed's student."""
    evaluation: dict
    """The first seed's student closed loop on the model (and the plant)."""


def clone_students(
    model_path: Path,
    experts_path: Path,
    folder: Path,
    seeds: list[int],
    max_epochs: int,
    plant_config: PlantConfig | None,
    pattern: str = "student-seed{seed}.pt",
) -> CloneRun:
    """Replay the experts into ``demos.parquet`` once, clone one student per seed (the student
    of seed k starts from SAC's seed-k actor), plot and evaluate the first one."""
    model, experts = NarxModel.load(model_path), ExpertSet.load(experts_path)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    demos = replay_experts(model, experts)
    layout = FrameLayout.of(model.channels)
    demos_path = folder / "demos.parquet"
    demos.to_parquet(
        demos_path,
        {
            "env_id": "tdcr/Reach-v0",
            "model": str(model_path),
            "experts": str(experts_path),
            "observation": f"ReachEnv: {demos.observation.shape[1] // layout.size} frames x {layout.size}",
        },
    )
    students, summaries, curve = {}, {}, folder / "clone_curve.png"
    for seed in seeds:
        env = ReachEnv(NarxBackend(model), LocalTask(goal_points(experts, model)[0]))
        result = clone(demos, env, SacConfig(seed=seed), CloneConfig(seed=seed, max_epochs=max_epochs))
        students[seed] = save_student(
            result,
            folder / pattern.format(seed=seed),
            {"seed": seed, "experts": str(experts_path), "model": str(model_path)},
        )
        summaries[seed] = result.summary()
        if seed == seeds[0]:
            plot_clone_curve(result, curve)
    evaluation = student_rollouts(students[seeds[0]], model_path, folder, plant_config)
    return CloneRun(demos_path, len(demos.step), students, summaries, curve, evaluation)


def clone_one_student(
    model_path: Path,
    experts_path: Path,
    folder: Path,
    seed: int,
    max_epochs: int,
    plant_config: PlantConfig | None,
) -> dict:
    """``tdcr clone``: one student (``student.pt``) with what :func:`clone_students` measured,
    also written to ``clone.json``."""
    run = clone_students(model_path, experts_path, folder, [seed], max_epochs, plant_config, "student.pt")
    payload = {
        "demos": str(run.demos_path),
        "transitions": run.transitions,
        "student": str(run.students[seed]),
        **run.summaries[seed],
        "curve": str(run.curve),
        "evaluation": run.evaluation,
    }
    write_json_atomic(Path(folder) / "clone.json", payload)
    return payload
