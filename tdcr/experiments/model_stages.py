"""The pipeline's sim experts: analytic policy gradients through the identified model (the
nominal one, which the identification-length study's cells train too) and through the
randomised ensemble (the robust one). Each takes the runner's
:class:`~tdcr.experiments.runner.Context` and reads its upstream stages' files."""

from __future__ import annotations

from tdcr.experiments import sysid_stages
from tdcr.experiments.runner import Context


def sim_expert_stage(ctx: Context) -> dict:
    """The sim expert by analytic policy gradients through the model (the identification-length
    study's cells run it too)."""
    from tdcr.policies.setup import RunSpec

    spec = RunSpec(backend="model", model_path=str(ctx.path("sysid/model.npz")), task="global")
    return _apg_sim_expert(ctx, spec, "sim_expert", "Sim expert")


def robust_sim_expert_stage(ctx: Context) -> dict:
    """The robust sim expert: analytic policy gradients on the randomised ensemble."""
    from tdcr.policies.setup import RunSpec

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
    return _apg_sim_expert(ctx, spec, "robust_sim_expert", "Robust sim expert")


def _apg_sim_expert(ctx: Context, spec, folder: str, title: str) -> dict:
    """A sim expert on ``spec`` with the profile's APG budget, in ``folder``, its lag bound the
    plant's measured lag."""
    from tdcr.apg.config import ApgConfig
    from tdcr.apg.sim_expert import train_apg_sim_expert

    budget = ApgConfig.for_budget(ctx.profile.sim_expert_steps, ctx.profile.sim_expert_evaluations)
    return train_apg_sim_expert(
        spec, budget, ctx.path(folder), ctx.seed, ctx.twin, title, sysid_stages.measured_lag_steps(ctx)
    )
