"""The pipeline's stages on the plant: the sample-complexity study (fig. 4.13), the local and
global policies from scratch (figs. 4.15–4.17), the warm starts beyond the thesis, and the
open-loop robustness runs (figs. 4.6, 4.7), and the identification-length study. Each takes the runner's
:class:`~tdcr.experiments.runner.Context` and reads its upstream stages' files."""

from __future__ import annotations

from dataclasses import replace

from tdcr.experiments.runner import Context


def beyond_stage(ctx: Context) -> dict:
    from tdcr.envs.tasks import EPISODE_STEPS
    from tdcr.experiments.beyond import beyond_arms
    from tdcr.experiments.study import run_study

    arms = beyond_arms(
        student_files(ctx),
        prior_data(ctx),
        str(ctx.path("sim_expert/best_policy.pt")),
        str(ctx.path("robust_sim_expert/best_policy.pt")),
        str(ctx.path("mpc/mpc_controller.json")),
        budget_steps=ctx.profile.beyond_episodes * EPISODE_STEPS,
    )
    config = study_config(
        ctx, arms, ctx.profile.beyond_episodes, ctx.profile.study_evaluations, ctx.profile.seeds
    )
    return run_study(config, ctx.path("beyond"), ctx.executor, ctx.workers, replace_changed=True)


def robustness_stage(ctx: Context) -> dict:
    from tdcr.experts.trajectories import ExpertSet
    from tdcr.plant.factory import build_plant
    from tdcr.policies.robustness import robustness_study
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


def study_config(ctx: Context, arms: dict, episodes: int, evaluations: int, seeds: int, **spec_changes):
    from tdcr.experiments.study import StudyConfig
    from tdcr.policies.setup import RunSpec

    spec = replace(RunSpec(backend="plant", task="local", twin_config=ctx.twin.to_dict()), **spec_changes)
    return StudyConfig(arms=arms, seeds=seeds, episodes=episodes, evaluations=evaluations, spec=spec)


def study_stage(ctx: Context) -> dict:
    from tdcr.experiments.study import run_study

    arms = {
        "random": None,
        "student": student_files(ctx),
        "sim_expert": [str(ctx.path("sim_expert/best_policy.pt"))],
    }
    config = study_config(
        ctx, arms, ctx.profile.study_episodes, ctx.profile.study_evaluations, ctx.profile.seeds
    )
    return run_study(config, ctx.path("study"), ctx.executor, ctx.workers, replace_changed=True)


def local_stage(ctx: Context) -> dict:
    from tdcr.experiments.study import run_study

    config = study_config(ctx, {"random": None}, ctx.profile.local_episodes, ctx.profile.study_evaluations, 1)
    return run_study(config, ctx.path("local"), ctx.executor, ctx.workers, replace_changed=True)


def prior_data(ctx: Context) -> list[str]:
    return [str(ctx.path("clone/demos.parquet")), str(ctx.path("sim_expert/rollouts.parquet"))]


def student_files(ctx: Context) -> list[str]:
    return [str(ctx.path(f"clone/student-seed{k}.pt")) for k in range(ctx.profile.seeds)]


def global_stage(ctx: Context) -> dict:
    from tdcr.experiments.beyond import global_arms
    from tdcr.experiments.study import run_study

    config = study_config(
        ctx,
        global_arms(student_files(ctx), prior_data(ctx)),
        ctx.profile.global_episodes,
        ctx.profile.global_evaluations,
        1,
        task="global",
        reward_axes="xz",
    )
    return run_study(config, ctx.path("global"), ctx.executor, ctx.workers, replace_changed=True)


def identification_length_stage(ctx: Context) -> dict:
    """The identification-length study at the profile's grid, with the local policy from
    scratch and the beyond-the-thesis arms (warm-started from this run's
    ``identification_samples``) on the same axes of total plant samples."""
    from tdcr.experiments.identification_length import run_length_study
    from tdcr.experiments.length_cells import LengthStudyConfig

    p = ctx.profile
    config = LengthStudyConfig.from_profile(p, ctx.twin)  # no sim experts: the pipeline trains its own
    learning = [(ctx.path("local/study.json"), 0), (ctx.path("beyond/study.json"), p.identification_samples)]
    return run_length_study(
        config, ctx.path("identification_length"), learning, ctx.executor, ctx.workers, False, True
    )
