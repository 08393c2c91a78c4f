"""The pipeline's identification stages: collect, repair, analyze, identify, validate, and the
ensemble of further models for the robust sim expert. Each takes the runner's
:class:`~tdcr.experiments.runner.Context` and reads its upstream stages' files, like
:mod:`tdcr.experiments.plant_stages`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from tdcr.experiments.runner import Context, Stage

if TYPE_CHECKING:
    from tdcr.experiments.profiles import Profile
    from tdcr.sysid.train import TrainConfig

STEP_RUN_SAMPLES = 200
"""Samples of the step run that compares model and plant (fig. 4.4): 5 s at 40 Hz."""

MAX_INVALID_FRACTION = 0.5
"""Repair refuses runs with more invalid samples than this (as ``tdcr sysid repair``)."""

CORRELATION_MAX_LAG = 40
"""Lags (samples) of the correlation analysis (fig. 3.8; as ``tdcr sysid analyze``)."""


def collect_stage(ctx: Context, excitation: str = "square") -> dict:
    """The identification, validation and step runs (the first two of ``excitation``)."""
    from tdcr.sysid.workflow import run_collect

    p = ctx.profile
    return run_collect(
        ctx.twin,
        ctx.path("sysid"),
        samples=p.identification_samples,
        validation_samples=p.validation_samples,
        step_samples=STEP_RUN_SAMPLES,
        excitation=excitation,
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


def pipeline_fit(profile: Profile, seed: int) -> TrainConfig:
    """The NARX fit of the pipeline's identification stages: the default delays, network and
    train / validation / test split, the profile's epoch caps, ``seed``'s initial weights."""
    from tdcr.sysid.train import TrainConfig

    return TrainConfig(seed=seed, br_epochs=profile.br_epochs, lm_epochs=profile.lm_epochs)


def shortest_identification(profile: Profile) -> int:
    """The shortest identification run (samples) from which the pipeline's fit takes every
    length (:func:`tdcr.sysid.train.shortest_run`; the seed and the epochs do not enter)."""
    from tdcr.sysid.train import shortest_run

    return shortest_run(pipeline_fit(profile, 0))


def identify_stage(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_identify

    return run_identify(
        ctx.path("sysid/identification.repaired.parquet"),
        ctx.path("sysid/model.npz"),
        pipeline_fit(ctx.profile, ctx.seed),
    )


def validate_stage(ctx: Context) -> dict:
    from tdcr.sysid.workflow import run_validate

    return run_validate(
        ctx.path("sysid/model.npz"),
        ctx.path("sysid/validation.repaired.parquet"),
        ctx.path("sysid/step.repaired.parquet"),
        ctx.path("sysid"),
    )


IDENTIFICATION_STAGES = [
    Stage(
        "collect",
        ("identification_samples", "validation_samples"),
        (),
        ("sysid/identification.parquet",),
        collect_stage,
    ),
    Stage("repair", (), ("collect",), ("sysid/identification.repaired.parquet",), repair_stage),
    Stage("analyze", (), ("repair",), ("sysid/correlation.json",), analyze_stage),
    Stage("identify", ("br_epochs", "lm_epochs"), ("repair",), ("sysid/model.npz",), identify_stage),
    Stage("validate", (), ("identify",), ("sysid/validation.json",), validate_stage),
]
"""The pipeline's first stages, from an empty folder to a validated model (the
identification-length study's cells run them too)."""


SELF_CHECK_START = {
    "transport_delay_s": 1.15,
    "motor_timeconst_s": 1.2,
    "youngs_modulus_pa": 1.1,
    "damping_time_s": 1.25,
    "tip_mass_kg": 1.2,
    "tendon_friction_n": 1.25,
    "pretension_n": 1.2,
}
"""On a twin the calibration starts from the twin's parameters scaled by these (away from
the answer) and must find its way back: the stage is a self-check."""

CALIBRATION_ON_ANOTHER_BENCH = (
    "the pipeline calibrates a bench from the built-in twin's geometry (the thesis's endoscope), and "
    "this bench has other channels: calibrate it with `tdcr plant calibrate --config` describing it"
)


def calibration_start(ctx: Context):
    """Where the calibration starts and what it estimates: on a twin, :data:`SELF_CHECK_START`
    away from it (parameters that are 0 there stay fixed: they cannot be searched as ratios);
    on a bench, the built-in twin (the thesis's endoscope). ``None`` for a bench of other
    channels."""
    from tdcr.plant import TwinConfig
    from tdcr.plant.factory import plant_channels
    from tdcr.plant.sections import twin_channels
    from tdcr.sysid.calibration import FREE_BY_DEFAULT
    from tdcr.sysid.replay import with_parameters

    if not isinstance(ctx.twin, TwinConfig):
        same = plant_channels(ctx.twin) == twin_channels(TwinConfig())
        return (TwinConfig(), FREE_BY_DEFAULT) if same else None
    free = tuple(name for name in FREE_BY_DEFAULT if getattr(ctx.twin, name) > 0)
    moved = {name: getattr(ctx.twin, name) * SELF_CHECK_START[name] for name in free}
    return with_parameters(ctx.twin, moved), free


def calibrate_stage(ctx: Context) -> dict:
    """The twin calibrated from the identification run's first ``calibration_samples``,
    compared with the NARX model on the validation run; on a twin, how well it recovered it
    (``self_check`` in ``twin.calibration.json``)."""
    from tdcr.io import write_json_atomic
    from tdcr.plant import TwinConfig
    from tdcr.sysid.calibrate import calibration_paths, run_calibrate
    from tdcr.sysid.calibration import CalibrationSettings
    from tdcr.sysid.identifiability import recovery

    out = ctx.path("calibration/twin.json")
    start = calibration_start(ctx)
    if start is None:
        skipped = {"skipped": CALIBRATION_ON_ANOTHER_BENCH}
        for path in (out, calibration_paths(out)["summary"]):
            write_json_atomic(path, skipped)
        return skipped
    config, free = start
    summary = run_calibrate(
        ctx.path("sysid/identification.parquet"),
        out,
        config,
        CalibrationSettings(free=free, seed=ctx.seed),
        ctx.path("sysid/validation.repaired.parquet"),
        ctx.path("sysid/model.npz"),
        executor=ctx.executor,
        workers=ctx.workers,
        force=True,
        progress=False,
        samples=ctx.profile.calibration_samples,
    )
    if isinstance(ctx.twin, TwinConfig):
        table = recovery(ctx.twin, TwinConfig.load(out), list(free))
        summary["self_check"] = {"met": all(row["met"] for row in table.values()), "recovery": table}
        write_json_atomic(calibration_paths(out)["summary"], summary)
    return summary


def measured_lag_steps(ctx: Context) -> int:
    """The plant's lag from command to tip (samples): the ``analyze`` stage's cross-correlation
    peak of the first command to its main output (fig. 3.8; A→x for the endoscope), which
    bounds a policy that sees only the current goal."""
    from tdcr.io import load_json_object

    return int(load_json_object(ctx.path("sysid/correlation.json"))["plant_lag_samples"])


def identify_member(job: tuple[Path, Path, TrainConfig]) -> dict:
    """``run_identify(recording, model file, config)`` of one ensemble model, as one job
    (top level, so that a worker process can run it)."""
    from tdcr.sysid.workflow import run_identify

    return run_identify(*job)


def ensemble_stage(ctx: Context) -> dict:
    """Two more NARX models for the robust sim expert: another initialisation on the same
    square-wave data, and one identified from a multisine run (livelier damping). The two fits
    run at once, on up to ``ctx.workers`` worker processes (each fit is seeded: on the local
    pool the same weights with one worker or two, tested); on a bench, one worker, one after
    the other."""
    from tdcr.executors import worker_pool
    from tdcr.sysid.workflow import run_collect, run_repair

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
    jobs = [
        (data, folder / name, pipeline_fit(p, seed))
        for name, data, seed in (
            ("model-seed1.npz", ctx.path("sysid/identification.repaired.parquet"), ctx.seed + 1),
            ("model-multisine.npz", folder / "identification.repaired.parquet", ctx.seed),
        )
    ]
    with worker_pool(ctx.executor, min(len(jobs), ctx.workers or len(jobs))) as pool:
        fitted = pool.map(identify_member, jobs)
    models = {target.name: record for (_, target, _), record in zip(jobs, fitted, strict=True)}
    return {"multisine": collected["identification"], "repair": repaired, "models": models}
