"""The pipeline's identification stages: collect, repair, analyze, identify, validate, and the
ensemble of further models for the robust sim expert. Each takes the runner's
:class:`~tdcr.experiments.runner.Context` and reads its upstream stages' files, like
:mod:`tdcr.experiments.plant_stages`."""

from __future__ import annotations

from tdcr.experiments.runner import Context

STEP_RUN_SAMPLES = 200
"""Samples of the step run that compares model and plant (fig. 4.4): 5 s at 40 Hz."""

MAX_INVALID_FRACTION = 0.5
"""Repair refuses runs with more invalid samples than this (as ``tdcr sysid repair``)."""

CORRELATION_MAX_LAG = 40
"""Lags (samples) of the correlation analysis (fig. 3.8; as ``tdcr sysid analyze``)."""


def collect_stage(ctx: Context) -> dict:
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


def repair_stage(ctx: Context) -> dict:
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


def analyze_stage(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_analyze

    return run_analyze(
        ctx.path("sysid/identification.repaired.parquet"), ctx.path("sysid"), max_lag=CORRELATION_MAX_LAG
    )


def identify_stage(ctx: Context) -> dict:
    from tdcr.sysid.train import TrainConfig
    from tdcr.sysid.workflow import run_identify

    config = TrainConfig(seed=ctx.seed, br_epochs=ctx.profile.br_epochs, lm_epochs=ctx.profile.lm_epochs)
    return run_identify(
        ctx.path("sysid/identification.repaired.parquet"), ctx.path("sysid/model.npz"), config
    )


def validate_stage(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_validate

    return run_validate(
        ctx.path("sysid/model.npz"),
        ctx.path("sysid/validation.repaired.parquet"),
        ctx.path("sysid/step.repaired.parquet"),
        ctx.path("sysid"),
    )


def measured_lag_steps(ctx: Context) -> int:
    """The plant's lag from command to tip (samples): the ``analyze`` stage's cross-correlation
    peak of the first command to its main output (fig. 3.8; A→x for the endoscope), which
    bounds a policy that sees only the current goal."""
    from tdcr.io import load_json_object

    return int(load_json_object(ctx.path("sysid/correlation.json"))["plant_lag_samples"])


def ensemble_stage(ctx: Context) -> dict:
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
