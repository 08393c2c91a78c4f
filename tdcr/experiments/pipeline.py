"""The main job: every stage from an empty folder to the report, each skipped when done.

A stage's outputs live in its own sub-folder of ``DIR``; ``DIR/pipeline.json`` records a
fingerprint (hash of the profile values the stage reads and of its upstream fingerprints)
per finished stage. A stage reruns when its fingerprint changes or an output is missing,
so a killed pipeline resumes where it stopped and an unchanged one does nothing.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from tdcr.io import write_json_atomic
from tdcr.plant import ConfigError, TwinConfig


@dataclass(frozen=True)
class Profile:
    """Budgets of one pipeline run (the stages read these by name; each stage's fingerprint
    holds the fields it reads)."""

    name: str
    identification_samples: int
    """Samples of the identification run (40 Hz: 36,000 = the thesis's 15 min)."""
    validation_samples: int
    """Samples of the separate validation run (thesis: 4,800 = 2 min)."""
    br_epochs: int
    """NARX stage 1 (Bayesian-regularised LM) epoch cap."""
    lm_epochs: int
    """NARX stage 2 (closed-loop LM) epoch cap."""
    expert_iterations: int
    """L-BFGS-B iterations per round of expert trajectory optimisation."""
    clone_epochs: int
    """Behaviour-cloning epoch cap."""
    sim_expert_steps: int
    """Simulated model steps of the sim expert's analytic-policy-gradient learner
    (iterations × 256 episodes × 120 steps)."""
    sim_expert_evaluations: int
    """Validations of the sim expert over its training."""
    seeds: int
    """Seeds per arm of the sample-complexity study and the beyond-the-thesis arms."""
    study_episodes: int
    """Plant episodes (× 200 steps) per trial of the sample-complexity study (thesis: 300)."""
    study_evaluations: int
    """Evaluations per study trial (thesis: 13)."""
    local_episodes: int
    """Plant episodes of the from-scratch local policy (thesis: 500)."""
    global_episodes: int
    """Plant episodes of the from-scratch global policy (thesis: 500)."""
    global_evaluations: int
    """Evaluations of the global policy on the skew-sine reference (thesis: 20)."""
    beyond_episodes: int
    """Plant episodes per trial of the beyond-the-thesis arms."""


PROFILES = {
    "quick": Profile(
        name="quick",
        identification_samples=6_000,
        validation_samples=1_200,
        br_epochs=15,
        lm_epochs=5,
        expert_iterations=30,
        clone_epochs=60,
        sim_expert_steps=2_500_000,
        sim_expert_evaluations=6,
        seeds=2,
        study_episodes=15,
        study_evaluations=5,
        local_episodes=20,
        global_episodes=20,
        global_evaluations=4,
        beyond_episodes=5,
    ),
    "thesis": Profile(
        name="thesis",
        identification_samples=36_000,
        validation_samples=4_800,
        br_epochs=60,
        lm_epochs=40,
        expert_iterations=60,
        clone_epochs=300,
        sim_expert_steps=30_000_000,
        sim_expert_evaluations=100,
        seeds=5,
        study_episodes=300,
        study_evaluations=13,
        local_episodes=500,
        global_episodes=500,
        global_evaluations=20,
        beyond_episodes=40,
    ),
}
"""``quick`` finishes in minutes and draws every figure; ``thesis`` uses the thesis's numbers
(its sim expert: 976 learner iterations; quick: 81)."""


STEP_RUN_SAMPLES = 200
"""Samples of the step run that compares model and plant (fig. 4.4): 5 s at 40 Hz."""
MAX_INVALID_FRACTION = 0.5
"""Repair refuses runs with more invalid samples than this (as ``tdcr sysid repair``)."""
CORRELATION_MAX_LAG = 40
"""Lags (samples) of the correlation analysis (fig. 3.8; as ``tdcr sysid analyze``)."""
SWEEP_GRID = 5
"""Points per axis of the plant's steady-state sweep (fig. 3.10)."""


@dataclass
class Stage:
    name: str
    reads: tuple[str, ...]
    """Profile fields the stage depends on."""
    upstream: tuple[str, ...]
    outputs: tuple[str, ...]
    """Files (relative to DIR) that must exist for the stage to count as done."""
    run: Callable[[Context], dict]


@dataclass
class Context:
    folder: Path
    profile: Profile
    twin: TwinConfig
    seed: int
    executor: str = "local"
    workers: int | None = None

    def path(self, relative: str) -> Path:
        return self.folder / relative


def _collect(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_collect

    p = ctx.profile
    return run_collect(
        ctx.twin,
        ctx.path("sysid"),
        samples=p.identification_samples,
        validation_samples=p.validation_samples,
        step_samples=STEP_RUN_SAMPLES,
        excitation="square",
        seed=ctx.seed,
        force=True,
    )


def _repair(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_repair

    return {
        kind: run_repair(
            ctx.path(f"sysid/{kind}.parquet"),
            ctx.path(f"sysid/{kind}.repaired.parquet"),
            max_invalid=MAX_INVALID_FRACTION,
            force=True,
        )
        for kind in ("identification", "validation", "step")
    }


def _analyze(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_analyze

    return run_analyze(
        ctx.path("sysid/identification.repaired.parquet"), ctx.path("sysid"), max_lag=CORRELATION_MAX_LAG
    )


def _identify(ctx: Context) -> dict:
    from tdcr.sysid.train import TrainConfig
    from tdcr.sysid.workflow import run_identify

    config = TrainConfig(seed=ctx.seed, br_epochs=ctx.profile.br_epochs, lm_epochs=ctx.profile.lm_epochs)
    return run_identify(
        ctx.path("sysid/identification.repaired.parquet"), ctx.path("sysid/model.npz"), config
    )


def _validate(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_validate

    return run_validate(
        ctx.path("sysid/model.npz"),
        ctx.path("sysid/validation.repaired.parquet"),
        ctx.path("sysid/step.repaired.parquet"),
        ctx.path("sysid"),
    )


def _plant(ctx: Context) -> dict:
    from tdcr.plant.workflow import plant_info_payload, run_characterise, run_sweep

    folder = ctx.path("plant")
    folder.mkdir(parents=True, exist_ok=True)
    return {
        "info": plant_info_payload(ctx.twin),
        "sweep": run_sweep(ctx.twin, folder, grid=SWEEP_GRID, extent=1.0),
        "characterisation": run_characterise(ctx.twin, folder),
    }


def _experts(ctx: Context) -> dict:
    from tdcr.experts.trajectories import ExpertConfig
    from tdcr.experts.workflow import run_experts

    folder = ctx.path("experts")
    folder.mkdir(parents=True, exist_ok=True)
    config = ExpertConfig(max_iterations=ctx.profile.expert_iterations, seed=ctx.seed)
    return run_experts(ctx.path("sysid/model.npz"), folder, config, ctx.path("plant/sweep.csv"))


def _clone(ctx: Context) -> dict:
    from tdcr.experiments.students import clone_students

    run = clone_students(
        ctx.path("sysid/model.npz"),
        ctx.path("experts/experts.npz"),
        ctx.path("clone"),
        list(range(ctx.profile.seeds)),
        ctx.profile.clone_epochs,
        ctx.twin,
    )
    return {"transitions": run.transitions, "students": run.summaries, "evaluation": run.evaluation}


def _sim_expert(ctx: Context) -> dict:
    """The sim expert by analytic policy gradients through the model."""
    from tdcr.agents.apg import ApgConfig
    from tdcr.agents.setup import RunSpec
    from tdcr.agents.sim_expert import train_apg_sim_expert

    spec = RunSpec(backend="model", model_path=str(ctx.path("sysid/model.npz")), task="global")
    return train_apg_sim_expert(
        spec,
        ApgConfig.for_budget(ctx.profile.sim_expert_steps, ctx.profile.sim_expert_evaluations),
        ctx.path("sim_expert"),
        ctx.seed,
        ctx.twin,
        "Sim expert",
    )


def _ensemble(ctx: Context) -> dict:
    """Two more NARX models for the robust sim expert: another initialisation on the same
    square-wave data, and one identified from a multisine run (livelier damping)."""
    from tdcr.sysid.train import TrainConfig
    from tdcr.sysid.workflow import run_collect, run_identify, run_repair

    p = ctx.profile
    folder = ctx.path("ensemble")
    collected = run_collect(
        ctx.twin,
        folder,
        samples=p.identification_samples,
        validation_samples=p.validation_samples,
        step_samples=STEP_RUN_SAMPLES,
        excitation="multisine",
        seed=ctx.seed,
        force=True,
    )
    repaired = run_repair(
        folder / "identification.parquet",
        folder / "identification.repaired.parquet",
        max_invalid=MAX_INVALID_FRACTION,
        force=True,
    )
    models = {}
    for name, data, seed in (
        ("model-seed1.npz", ctx.path("sysid/identification.repaired.parquet"), ctx.seed + 1),
        ("model-multisine.npz", folder / "identification.repaired.parquet", ctx.seed),
    ):
        config = TrainConfig(seed=seed, br_epochs=p.br_epochs, lm_epochs=p.lm_epochs)
        models[name] = run_identify(data, folder / name, config)
    return {"multisine": collected["identification"], "repair": repaired, "models": models}


def _robust_sim_expert(ctx: Context) -> dict:
    """The robust sim expert: analytic policy gradients on the randomised ensemble."""
    from tdcr.agents.apg import ApgConfig
    from tdcr.agents.setup import RunSpec
    from tdcr.agents.sim_expert import train_apg_sim_expert

    spec = RunSpec(
        backend="model",
        model_path=str(ctx.path("sysid/model.npz")),
        ensemble_paths=(
            str(ctx.path("ensemble/model-seed1.npz")),
            str(ctx.path("ensemble/model-multisine.npz")),
        ),
        randomise_delay_steps=2,
        randomise_gain=0.1,
        randomisation_seed=ctx.seed,
        task="global",
    )
    return train_apg_sim_expert(
        spec,
        ApgConfig.for_budget(ctx.profile.sim_expert_steps, ctx.profile.sim_expert_evaluations),
        ctx.path("robust_sim_expert"),
        ctx.seed,
        ctx.twin,
        "Robust sim expert",
    )


def _beyond(ctx: Context) -> dict:
    from tdcr.experiments.beyond import beyond_arms
    from tdcr.experiments.study import run_study

    arms = beyond_arms(
        _students(ctx),
        _prior_data(ctx),
        str(ctx.path("sim_expert/best_policy.pt")),
        str(ctx.path("robust_sim_expert/best_policy.pt")),
    )
    config = _study_config(
        ctx, arms, ctx.profile.beyond_episodes, ctx.profile.study_evaluations, ctx.profile.seeds
    )
    return run_study(config, ctx.path("beyond"), ctx.executor, ctx.workers)


def _robustness(ctx: Context) -> dict:
    from tdcr.agents.robustness import robustness_study
    from tdcr.experts.trajectories import ExpertSet
    from tdcr.plant.factory import build_plant
    from tdcr.sysid.narx import NarxModel

    experts = ExpertSet.load(ctx.path("experts/experts.npz"))
    model = NarxModel.load(ctx.path("sysid/model.npz"))
    return robustness_study(
        model,
        experts,
        ctx.path("sim_expert/best_policy.pt"),
        build_plant(ctx.twin),
        ctx.path("robustness"),
        repeats=5,
    )


def _study_config(ctx: Context, arms: dict, episodes: int, evaluations: int, seeds: int, **spec_changes):
    from tdcr.agents.setup import RunSpec
    from tdcr.experiments.study import StudyConfig

    spec = replace(RunSpec(backend="plant", task="local", twin_config=ctx.twin.to_dict()), **spec_changes)
    return StudyConfig(arms=arms, seeds=seeds, episodes=episodes, evaluations=evaluations, spec=spec)


def _study(ctx: Context) -> dict:
    from tdcr.experiments.study import run_study

    arms = {
        "random": None,
        "student": _students(ctx),
        "sim_expert": [str(ctx.path("sim_expert/best_policy.pt"))],
    }
    config = _study_config(
        ctx, arms, ctx.profile.study_episodes, ctx.profile.study_evaluations, ctx.profile.seeds
    )
    return run_study(config, ctx.path("study"), ctx.executor, ctx.workers)


def _local(ctx: Context) -> dict:
    from tdcr.experiments.study import run_study

    config = _study_config(
        ctx, {"random": None}, ctx.profile.local_episodes, ctx.profile.study_evaluations, 1
    )
    return run_study(config, ctx.path("local"), ctx.executor, ctx.workers)


def _prior_data(ctx: Context) -> list[str]:
    return [str(ctx.path("clone/demos.parquet")), str(ctx.path("sim_expert/rollouts.parquet"))]


def _students(ctx: Context) -> list[str]:
    return [str(ctx.path(f"clone/student-seed{k}.pt")) for k in range(ctx.profile.seeds)]


def _global(ctx: Context) -> dict:
    from tdcr.experiments.beyond import global_arms
    from tdcr.experiments.study import run_study

    config = _study_config(
        ctx,
        global_arms(_students(ctx), _prior_data(ctx)),
        ctx.profile.global_episodes,
        ctx.profile.global_evaluations,
        1,
        task="global",
        reward_axes="xz",
    )
    return run_study(config, ctx.path("global"), ctx.executor, ctx.workers)


def _report(ctx: Context) -> dict:
    from tdcr.report.build import build_report

    return build_report(ctx.folder)


STAGES = [
    Stage(
        "collect",
        ("identification_samples", "validation_samples"),
        (),
        ("sysid/identification.parquet",),
        _collect,
    ),
    Stage("repair", (), ("collect",), ("sysid/identification.repaired.parquet",), _repair),
    Stage("analyze", (), ("repair",), ("sysid/correlation.json",), _analyze),
    Stage("identify", ("br_epochs", "lm_epochs"), ("repair",), ("sysid/model.npz",), _identify),
    Stage("validate", (), ("identify",), ("sysid/validation.json",), _validate),
    Stage("plant", (), (), ("plant/characterisation.json", "plant/sweep.csv"), _plant),
    Stage("experts", ("expert_iterations",), ("identify", "plant"), ("experts/experts.npz",), _experts),
    Stage("clone", ("clone_epochs", "seeds"), ("experts",), ("clone/student-seed0.pt",), _clone),
    Stage(
        "sim_expert",
        ("sim_expert_steps", "sim_expert_evaluations"),
        ("identify",),
        ("sim_expert/best_policy.pt", "sim_expert/sim_expert.json", "sim_expert/rollouts.parquet"),
        _sim_expert,
    ),
    Stage(
        "study",
        ("seeds", "study_episodes", "study_evaluations"),
        ("clone", "sim_expert"),
        ("study/study.json",),
        _study,
    ),
    Stage(
        "ensemble",
        ("identification_samples", "validation_samples", "br_epochs", "lm_epochs"),
        ("repair",),
        ("ensemble/model-seed1.npz", "ensemble/model-multisine.npz"),
        _ensemble,
    ),
    Stage(
        "robust_sim_expert",
        ("sim_expert_steps", "sim_expert_evaluations"),
        ("identify", "ensemble"),
        ("robust_sim_expert/best_policy.pt", "robust_sim_expert/sim_expert.json"),
        _robust_sim_expert,
    ),
    Stage(
        "beyond",
        ("seeds", "beyond_episodes", "study_evaluations"),
        ("clone", "sim_expert", "robust_sim_expert"),
        ("beyond/study.json",),
        _beyond,
    ),
    Stage("robustness", (), ("experts", "sim_expert"), ("robustness/robustness.json",), _robustness),
    Stage(
        "local",
        ("local_episodes", "study_evaluations"),
        (),
        ("local/study.json", "local/best_rollouts.png"),
        _local,
    ),
    Stage(
        "global",
        ("global_episodes", "global_evaluations", "seeds"),
        ("clone", "sim_expert"),
        ("global/trials/random-seed0/final_rollout.png",),
        _global,
    ),
    Stage(
        "report",
        (),
        (
            "validate",
            "study",
            "local",
            "global",
            "plant",
            "analyze",
            "clone",
            "sim_expert",
            "robustness",
            "robust_sim_expert",
            "beyond",
        ),
        ("report.html",),
        _report,
    ),
]


def fingerprint(stage: Stage, profile: Profile, twin: TwinConfig, seed: int, done: dict[str, Any]) -> str:
    payload = {
        "stage": stage.name,
        "profile": {k: getattr(profile, k) for k in stage.reads},
        "twin": twin.to_dict(),
        "seed": seed,
        "upstream": {
            name: [done.get(name, {}).get("fingerprint"), done.get(name, {}).get("finished")]
            for name in stage.upstream
        },
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def run_pipeline(
    folder: Path,
    profile: Profile,
    twin: TwinConfig,
    seed: int = 0,
    executor: str = "local",
    workers: int | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Run every stage that is not already done; returns the state of all stages."""
    if not isinstance(twin, TwinConfig):
        raise ConfigError(
            "the pipeline's plant stage is the twin's fidelity report, so it runs on the twin only; "
            "on the bench run the stages' own commands (README: Running on the bench)"
        )
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state_path = folder / "pipeline.json"
    done = json.loads(state_path.read_text())["stages"] if state_path.exists() else {}
    ctx = Context(folder, profile, twin, seed, executor, workers)
    write_json_atomic(
        folder / "pipeline_config.json", {"profile": asdict(profile), "twin": twin.to_dict(), "seed": seed}
    )
    started = time.perf_counter()
    for number, stage in enumerate(STAGES, start=1):
        key = fingerprint(stage, profile, twin, seed, done)
        complete = all((folder / output).exists() for output in stage.outputs)
        if done.get(stage.name, {}).get("fingerprint") == key and complete:
            log(f"[{number}/{len(STAGES)}] {stage.name}: up to date, skipped")
            continue
        elapsed = time.perf_counter() - started
        log(f"[{number}/{len(STAGES)}] {stage.name} ... (pipeline {elapsed:.0f} s so far)")
        stage_started = time.perf_counter()
        stage.run(ctx)
        done[stage.name] = {
            "fingerprint": key,
            "seconds": time.perf_counter() - stage_started,
            "finished": time.time(),
        }
        write_json_atomic(state_path, {"profile": profile.name, "stages": done})
        log(f"[{number}/{len(STAGES)}] {stage.name} done in {done[stage.name]['seconds']:.0f} s")
    return {
        "folder": str(folder),
        "profile": profile.name,
        "stages": done,
        "seconds": time.perf_counter() - started,
    }
