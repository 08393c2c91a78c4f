"""The study of the warm starts beyond the thesis at full size: every warm-start arm over 5
seeds on the twin, plus the global policy's arms, starting from a finished quick pipeline (``make demo``).

It makes what the quick profile has too little of: a student per seed, and sim experts
trained for ``--expert-steps`` on the model, plain and on the randomised ensemble of the
pipeline's ``ensemble`` stage (both rolled out zero-shot on the plant). The ``sim_expert``
arm and the prior rollouts are the pipeline's own sim expert (as in the recorded run); the
``robust_sim_expert`` arm is the long-trained robust one. Then it runs
:func:`tdcr.experiments.beyond.beyond_arms` (local task) and
:func:`tdcr.experiments.beyond.global_arms` (global task) with the study's statistics.
Finished parts and trials are skipped on a rerun. Prints one JSON object.

    python benchmarks/beyond_study.py --pipeline runs/demo --out runs/beyond-full
        [--seeds 5] [--episodes 40] [--global-episodes 100] [--expert-steps 100000] [--workers 2]
        [--clone-epochs 60] [--arms NAME,...] [--global-arms NAME,...]

``--arms`` and ``--global-arms`` run a subset of the arms (default: all of them).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import torch

from tdcr.apg.sim_expert import train_sim_expert
from tdcr.experiments.beyond import beyond_arms, global_arms
from tdcr.experiments.study import StudyConfig, run_study
from tdcr.imitation.students import clone_students
from tdcr.plant import TwinConfig
from tdcr.policies.setup import RunSpec


def sim_expert(pipeline: Path, folder: Path, steps: int, robust: bool) -> dict:
    """A (robust) sim expert trained for ``steps``, or the one already in ``folder``."""
    if (folder / "sim_expert.json").exists():
        return json.loads((folder / "sim_expert.json").read_text())
    spec = RunSpec(backend="model", model_path=str(pipeline / "sysid/model.npz"), task="global")
    if robust:
        ensemble = pipeline / "ensemble"
        spec = replace(
            spec,
            ensemble_paths=(str(ensemble / "model-seed1.npz"), str(ensemble / "model-multisine.npz")),
            randomise_delay_steps=2,
            randomise_gain=0.1,
        )
    title = "Robust sim expert" if robust else "Sim expert"
    return train_sim_expert(spec, steps, 11, folder, 0, TwinConfig(), title)


def chosen(arms: dict, names: list[str] | None, option: str) -> dict:
    """The arms named in ``names`` (all when None); an unknown name is refused, listing the known."""
    if names is None:
        return arms
    unknown = sorted(set(names) - set(arms))
    if unknown:
        raise SystemExit(f"{option}: unknown arm(s) {', '.join(unknown)}; known: {', '.join(arms)}")
    return {name: arms[name] for name in names}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", type=Path, default=Path("runs/demo"))
    parser.add_argument("--out", type=Path, default=Path("runs/beyond-full"))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--global-episodes", type=int, default=100)
    parser.add_argument("--expert-steps", type=int, default=100_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--clone-epochs", type=int, default=60, help="behaviour-cloning epochs at most")
    names = lambda text: text.split(",")  # noqa: E731
    parser.add_argument("--arms", type=names, default=None, help="local arms to run, comma-separated")
    parser.add_argument("--global-arms", type=names, default=None, help="global arms to run, comma-separated")
    args = parser.parse_args()
    # The arms' names do not depend on their files: refuse an unknown one before any work.
    files = (["student.pt"], ["prior.parquet"])
    chosen(beyond_arms(*files, "sim_expert.pt", "robust.pt"), args.arms, "--arms")
    chosen(global_arms(*files), args.global_arms, "--global-arms")
    torch.set_num_threads(1)
    inputs = args.out / "inputs"
    seeds = list(range(args.seeds))
    students_folder = inputs / "clone"
    if not all((students_folder / f"student-seed{k}.pt").exists() for k in seeds):
        clone_students(
            args.pipeline / "sysid/model.npz",
            args.pipeline / "experts/experts.npz",
            students_folder,
            seeds,
            args.clone_epochs,
            None,
        )
    students = [str(students_folder / f"student-seed{k}.pt") for k in seeds]
    plain = sim_expert(args.pipeline, inputs / "sim_expert", args.expert_steps, robust=False)
    robust = sim_expert(args.pipeline, inputs / "robust_sim_expert", args.expert_steps, robust=True)
    pipeline_expert = args.pipeline / "sim_expert"
    prior = [str(students_folder / "demos.parquet"), str(pipeline_expert / "rollouts.parquet")]
    plant = RunSpec(backend="plant", task="local")
    local = StudyConfig(
        arms=chosen(
            beyond_arms(students, prior, str(pipeline_expert / "best_policy.pt"), robust["policy"]),
            args.arms,
            "--arms",
        ),
        seeds=args.seeds,
        episodes=args.episodes,
        evaluations=12,
        spec=plant,
    )
    global_ = StudyConfig(
        arms=chosen(global_arms(students, prior), args.global_arms, "--global-arms"),
        seeds=1,
        episodes=args.global_episodes,
        evaluations=11,
        spec=replace(plant, task="global", reward_axes="xz"),
    )
    results = {
        "sim_experts_zero_shot_on_plant": {
            name: {k: v for k, v in expert["rollouts"]["plant"].items() if k != "plot"}
            for name, expert in (("sim_expert", plain), ("robust_sim_expert", robust))
        },
        "local": run_study(local, args.out / "local", workers=args.workers),
        "global": run_study(global_, args.out / "global", workers=args.workers),
    }
    print(
        json.dumps({k: v if k == "sim_experts_zero_shot_on_plant" else v["arms"] for k, v in results.items()})
    )


if __name__ == "__main__":
    main()
