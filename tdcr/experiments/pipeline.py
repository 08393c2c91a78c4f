"""The main job: every stage from an empty folder to the report, each skipped when done.

The stage table (:data:`STAGES`) and the stages of the model-based controllers are defined
here (the twin's fidelity report, experts, students, MPC beside them); the sim experts are
:mod:`tdcr.experiments.model_stages`, the identification stages
:mod:`tdcr.experiments.sysid_stages`, the stages on the plant
:mod:`tdcr.experiments.plant_stages`; the budgets are :mod:`tdcr.experiments.profiles`;
the runner that fingerprints the stages and resumes a killed run is
:mod:`tdcr.experiments.runner`.
"""

from __future__ import annotations

from pathlib import Path

from tdcr.errors import TdcrError
from tdcr.experiments import model_stages, plant_stages, sysid_stages
from tdcr.experiments.profiles import PROFILES, Profile
from tdcr.experiments.runner import Context, Stage, fingerprint, run_stages
from tdcr.io import write_json_atomic
from tdcr.plant import TwinConfig
from tdcr.plant.factory import PlantConfig

__all__ = ["PROFILES", "STAGES", "Profile", "fingerprint", "run_pipeline"]

CHARACTERISATION_ON_A_BENCH = (
    "the fidelity report compares what the tracker reports with the twin's true tip position; "
    "a bench has no ground truth, so only the sweep ran"
)


def sweep_points_per_motor(ctx: Context) -> int:
    """The profile's sweep grid for this robot (:func:`~tdcr.experts.points.points_per_motor`:
    about ``sweep_grid``² points, each held ≥ 3 s, whatever the robot; two sections: 3⁴ = 81
    for 5² = 25)."""
    from tdcr.experts.points import points_per_motor
    from tdcr.plant.factory import plant_channels

    return points_per_motor(ctx.profile.sweep_grid, plant_channels(ctx.twin).n_commands)


def _plant(ctx: Context) -> dict:
    """The plant's steady-state sweep and, on the twin, its fidelity report. On a bench the
    report is skipped (it reads the twin's ground truth, which a bench does not have) and
    ``characterisation.json`` says so."""
    from tdcr.plant.workflow import plant_info_payload, run_characterise, run_sweep

    folder = ctx.path("plant")
    folder.mkdir(parents=True, exist_ok=True)
    sweep = run_sweep(ctx.twin, folder, grid=sweep_points_per_motor(ctx), extent=1.0)
    if not isinstance(ctx.twin, TwinConfig):
        skipped = {"skipped": CHARACTERISATION_ON_A_BENCH}
        write_json_atomic(folder / "characterisation.json", skipped)
        return {"info": ctx.twin.to_dict(), "sweep": sweep, "characterisation": skipped}
    return {
        "info": plant_info_payload(ctx.twin),
        "sweep": sweep,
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
    from tdcr.imitation.students import clone_students

    run = clone_students(
        ctx.path("sysid/model.npz"),
        ctx.path("experts/experts.npz"),
        ctx.path("clone"),
        list(range(ctx.profile.seeds)),
        ctx.profile.clone_epochs,
        ctx.twin,
    )
    return {"transitions": run.transitions, "students": run.summaries, "evaluation": run.evaluation}


def _mpc(ctx: Context) -> dict:
    """MPC on the identified model beside the student (seed 0) and the sim experts, on the
    evaluation protocol, on the model and on the twin (the report's controller table), and
    MPC for the twin as a controller file (a residual guide for `tdcr train` and studies)."""
    from tdcr.control import MpcConfig
    from tdcr.policies.mpc import CONTROLLER_FILE, controllers_on_protocol, export_mpc

    policies = {
        "student": ctx.path("clone/student-seed0.pt"),
        "sim_expert": ctx.path("sim_expert/best_policy.pt"),
        "robust_sim_expert": ctx.path("robust_sim_expert/best_policy.pt"),
    }
    config = MpcConfig(horizon=ctx.profile.mpc_horizon, iterations=ctx.profile.mpc_iterations)
    model = ctx.path("sysid/model.npz")
    controller = export_mpc(model, config, ctx.path("mpc") / CONTROLLER_FILE, "plant", ctx.twin.to_dict())
    payload = controllers_on_protocol(model, config, policies, ctx.path("mpc"), ctx.twin.to_dict())
    return {**payload, "controller_file": str(controller)}


def _report(ctx: Context) -> dict:
    from tdcr.report.build import build_report

    return build_report(ctx.folder)


STAGES = [
    *sysid_stages.IDENTIFICATION_STAGES,
    Stage(
        "calibrate",
        ("calibration_samples",),
        ("repair", "identify"),
        ("calibration/twin.json", "calibration/twin.calibration.json"),
        sysid_stages.calibrate_stage,
    ),
    Stage("plant", ("sweep_grid",), (), ("plant/characterisation.json", "plant/sweep.csv"), _plant),
    Stage("experts", ("expert_iterations",), ("identify", "plant"), ("experts/experts.npz",), _experts),
    Stage("clone", ("clone_epochs", "seeds"), ("experts",), ("clone/student-seed0.pt",), _clone),
    Stage(
        "sim_expert",
        ("sim_expert_steps", "sim_expert_evaluations"),
        ("identify", "analyze"),
        ("sim_expert/best_policy.pt", "sim_expert/sim_expert.json", "sim_expert/rollouts.parquet"),
        model_stages.sim_expert_stage,
    ),
    Stage(
        "study",
        ("seeds", "study_episodes", "study_evaluations"),
        ("clone", "sim_expert"),
        ("study/study.json",),
        plant_stages.study_stage,
    ),
    Stage(
        "ensemble",
        ("identification_samples", "validation_samples", "br_epochs", "lm_epochs"),
        ("repair",),
        ("ensemble/model-seed1.npz", "ensemble/model-multisine.npz"),
        sysid_stages.ensemble_stage,
    ),
    Stage(
        "robust_sim_expert",
        ("sim_expert_steps", "sim_expert_evaluations"),
        ("identify", "analyze", "ensemble"),
        ("robust_sim_expert/best_policy.pt", "robust_sim_expert/sim_expert.json"),
        model_stages.robust_sim_expert_stage,
    ),
    Stage(
        "mpc",
        ("mpc_horizon", "mpc_iterations"),
        ("identify", "clone", "sim_expert", "robust_sim_expert"),
        ("mpc/mpc.json", "mpc/mpc_plant_step.png", "mpc/mpc_controller.json"),
        _mpc,
    ),
    Stage(
        "beyond",
        ("seeds", "beyond_episodes", "study_evaluations"),
        ("clone", "sim_expert", "robust_sim_expert", "mpc"),
        ("beyond/study.json",),
        plant_stages.beyond_stage,
    ),
    Stage(
        "robustness",
        (),
        ("experts", "sim_expert"),
        ("robustness/robustness.json",),
        plant_stages.robustness_stage,
    ),
    Stage(
        "local",
        ("local_episodes", "study_evaluations"),
        (),
        ("local/study.json", "local/best_rollouts.png"),
        plant_stages.local_stage,
    ),
    Stage(
        "global",
        ("global_episodes", "global_evaluations", "seeds"),
        ("clone", "sim_expert"),
        ("global/trials/random-seed0/final_rollout.png",),
        plant_stages.global_stage,
    ),
    Stage(
        "identification_length",
        (
            "length_study_lengths",
            "length_study_excitations",
            "length_study_seeds",
            "validation_samples",
            "br_epochs",
            "lm_epochs",
            "mpc_horizon",
            "mpc_iterations",
            "identification_samples",
        ),
        ("local", "beyond"),
        ("identification_length/identification_length.json", "identification_length/total_samples.png"),
        plant_stages.identification_length_stage,
    ),
    Stage(
        "report",
        (),
        (
            "identification_length",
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
            "mpc",
        ),
        ("report.html",),
        _report,
    ),
]


def run_pipeline(
    folder: Path, profile: Profile, twin: PlantConfig, identification_samples: int | None = None, **options
) -> dict:
    """Run every stage of :data:`STAGES` that is not already done (``options``:
    :func:`tdcr.experiments.runner.run_stages`'s seed, executor, workers, log). Returns what
    ``tdcr pipeline`` prints: where the report and its summary are, the stages that ran now
    (``stages_run``; a resumed run skips the rest), the seconds, and every stage's state. The
    profile is taken :meth:`~tdcr.experiments.profiles.Profile.for_robot` the twin or bench
    (its identification length grows with the command→output paths, or is
    ``identification_samples`` when given; ``pipeline_config.json`` records it)."""
    from tdcr.plant.factory import plant_channels
    from tdcr.sysid.train import BLOCK_DELAYS

    channels = plant_channels(twin)
    robot_profile = profile.for_robot(channels.n_commands, channels.n_outputs, identification_samples)
    shortest = sysid_stages.shortest_identification(robot_profile)
    if robot_profile.identification_samples < shortest:
        raise TdcrError(
            f"an identification run of {robot_profile.identification_samples} samples is too short for "
            f"the pipeline's NARX fit (each of its train, validation and test blocks must hold more "
            f"than {BLOCK_DELAYS} × its longest delay): give at least {shortest} samples"
        )
    state = run_stages(STAGES, folder, robot_profile, twin, **options)
    return {
        "report": str(Path(folder) / "report.html"),
        "summary": str(Path(folder) / "summary.json"),
        "seconds": state["seconds"],
        "stages_run": state["ran"],
        "stages": state["stages"],
    }
