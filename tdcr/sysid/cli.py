"""``tdcr sysid ...``: collect → repair → analyze → identify → validate (thesis §3.3)."""

from __future__ import annotations

from pathlib import Path

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    executor_option,
    force_option,
    json_option,
    out_option,
    prepare_output,
    refuse_existing,
    seed_option,
    workers_option,
)
from tdcr.plant.factory import plant_config_from
from tdcr.sysid.calibration import FREE_BY_DEFAULT, FREEABLE, CalibrationSettings
from tdcr.sysid.workflow import (
    run_analyze,
    run_choose_delays,
    run_collect,
    run_identify,
    run_repair,
    run_validate,
)


class DelaysType(click.ParamType):
    """``--delays``: a whole number of samples >= 1, or ``auto``."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if value == "auto" or (isinstance(value, int) and value >= 1):
            return value
        text = str(value).strip()
        if text.isdigit() and int(text) >= 1:
            return int(text)
        self.fail(f"{value!r} is neither a whole number >= 1 nor 'auto'", param, ctx)


DELAYS = DelaysType()


@click.group()
def sysid() -> None:
    """System identification: excitation runs, gap repair, correlation analysis, NARX fit and validation."""


@sysid.command("collect")
@config_option
@seed_option
@out_option("runs/sysid")
@click.option(
    "--samples",
    type=click.IntRange(min=1),
    default=36_000,
    show_default=True,
    help="Identification run length (40 Hz: 36,000 = 15 min).",
)
@click.option(
    "--validation-samples",
    type=click.IntRange(min=1),
    default=4_800,
    show_default=True,
    help="Separate validation run after a reset (4,800 = 2 min).",
)
@click.option(
    "--step-samples",
    type=click.IntRange(min=80),
    default=200,
    show_default=True,
    help="Step-response run (4 mm on A after 1 s).",
)
@click.option("--excitation", type=click.Choice(["square", "multisine"]), default="square", show_default=True)
@click.option(
    "--resume",
    is_flag=True,
    help="Continue the runs a crash left unfinished in --out (same options); finished runs are kept.",
)
@force_option
@json_option
def collect(
    config_path, seed, out, samples, validation_samples, step_samples, excitation, resume, force, as_json
) -> None:
    """Record identification, validation and step runs on the twin (Parquet, crash-safe)."""
    if resume and force:
        raise click.UsageError("--resume continues the runs in --out, --force overwrites them: pick one")
    config = plant_config_from(config_path, seed)
    folder = prepare_output(out, force or resume, "identification.parquet")
    emit(
        run_collect(
            config, folder, samples, validation_samples, step_samples, excitation, config.seed, force, resume
        ),
        as_json,
    )


@sysid.command("repair")
@click.argument("source", type=EXISTING_FILE)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Repaired recording (default: SOURCE with suffix .repaired.parquet).",
)
@click.option(
    "--max-invalid",
    type=click.FloatRange(0, 1),
    default=0.5,
    show_default=True,
    help="Refuse runs with a larger fraction of invalid samples.",
)
@force_option
@json_option
def repair(source, out, max_invalid, force, as_json) -> None:
    """Fill invalid tracker samples (thesis §3.3.2, appendix A) and check the method (fig. 4.2)."""
    target = out or source.with_name(f"{source.stem}.repaired.parquet")
    emit(run_repair(source, target, max_invalid, force), as_json)


@sysid.command("import")
@click.argument("table", type=EXISTING_FILE)
@click.option(
    "--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="Recording to write."
)
@click.option("--command", "commands", multiple=True, required=True, help="A command column, NAME[:UNIT].")
@click.option("--output", "outputs", multiple=True, required=True, help="An output column, NAME[:UNIT].")
@click.option("--time", "time_column", default=None, help="Column of sample times (s).")
@click.option(
    "--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True), default=None, help="Sample rate (Hz)."
)
@click.option(
    "--kind",
    type=click.Choice(["identification", "validation"]),
    default="identification",
    show_default=True,
)
@force_option
@json_option
def import_command(table, out, commands, outputs, time_column, rate_hz, kind, force, as_json) -> None:
    """Import another system's CSV table (one row per sample) as a recording."""
    from tdcr.sysid.tabular import ColumnSpec, import_table

    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to overwrite it")
    specs = [ColumnSpec.parse(c) for c in commands], [ColumnSpec.parse(o) for o in outputs]
    recording = import_table(table, *specs, kind, time_column, rate_hz)
    recording.write(out, force=force)
    emit(
        {
            "file": str(out),
            "samples": len(recording),
            "invalid_fraction": float(1 - recording.valid.mean()),
            "channels": recording.metadata["channels"],
        },
        as_json,
    )


@sysid.command("recover")
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@json_option
def recover_command(recording, as_json) -> None:
    """Close the journal of a crashed run into RECORDING (marked incomplete)."""
    from tdcr.sysid.recording import recover

    recovered = recover(recording)
    emit({"file": str(recording), "samples": len(recovered), "complete": False}, as_json)


@sysid.command("analyze")
@click.argument("source", type=EXISTING_FILE)
@out_option("runs/sysid")
@click.option("--max-lag", type=click.IntRange(min=1), default=40, show_default=True)
@force_option
@json_option
def analyze(source, out, max_lag, force, as_json) -> None:
    """Auto- and cross-correlations with peak lags (thesis fig. 3.8): they justify the delays."""
    refuse_existing(out, force, "correlation.json", "correlation.png")
    emit(run_analyze(source, out, max_lag), as_json)


@sysid.command("identify")
@click.argument("source", type=EXISTING_FILE)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("runs/sysid/model.npz"),
    show_default=True,
)
@click.option(
    "--delays",
    type=DELAYS,
    default="10",
    show_default=True,
    help="Input and feedback delays 1..N, or 'auto': chosen from the recording's correlations "
    "(inputs 1..the peak lag of the strong command→output pairs, feedback 1..the outputs' 1/e "
    "memory, at most the input reach; see `tdcr sysid analyze`).",
)
@click.option(
    "--max-lag",
    type=click.IntRange(min=1),
    default=40,
    show_default=True,
    help="Longest lag the correlations of --delays auto look at (samples).",
)
@click.option("--hidden", type=click.IntRange(min=1), default=20, show_default=True)
@click.option(
    "--br-epochs",
    type=click.IntRange(min=0),
    default=60,
    show_default=True,
    help="Stage 1 (Bayesian-regularised LM) epoch cap.",
)
@click.option(
    "--lm-epochs",
    type=click.IntRange(min=0),
    default=40,
    show_default=True,
    help="Stage 2 (closed-loop LM) epoch cap; 0 skips stage 2.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the initial weights.")
@force_option
@json_option
def identify_command(
    source, out, delays, max_lag, hidden, br_epochs, lm_epochs, seed, force, as_json
) -> None:
    """Fit the NARX model in two stages (series-parallel trainbr, then closed-loop trainlm)."""
    from tdcr.sysid.network import NarxStructure
    from tdcr.sysid.train import TrainConfig

    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to overwrite it")
    choice = None
    if delays == "auto":
        choice = run_choose_delays(source, max_lag)
        input_delays, feedback_delays = choice.input_delays, choice.feedback_delays
    else:
        input_delays = feedback_delays = tuple(range(1, delays + 1))
    structure = NarxStructure(input_delays, feedback_delays, hidden)
    config = TrainConfig(structure=structure, seed=seed, br_epochs=br_epochs, lm_epochs=lm_epochs)
    payload = run_identify(source, out, config)
    if choice is not None:
        payload["delay_choice"] = choice.to_dict()
    emit(payload, as_json)


@sysid.command("validate")
@click.argument("model", type=EXISTING_FILE)
@click.argument("run", type=EXISTING_FILE)
@click.option(
    "--step", type=EXISTING_FILE, default=None, help="A step run to compare model and plant (fig. 4.4)."
)
@out_option("runs/sysid")
@force_option
@json_option
def validate_command(model, run, step, out, force, as_json) -> None:
    """Free-run the model over a separate run: RMSE, max error as % of range, bias; plots."""
    refuse_existing(out, force, "validation.json", "validation.png")
    emit(run_validate(model, run, step, out), as_json)


@click.command("calibrate")
@click.argument("recording", type=EXISTING_FILE)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("runs/calibration/twin.json"),
    show_default=True,
    help="The calibrated twin config; its report goes beside it (<stem>.calibration.json, .png).",
)
@click.option("--validation", type=EXISTING_FILE, default=None, help="A separate run to compare on.")
@click.option(
    "--model", type=EXISTING_FILE, default=None, help="A NARX model file to compare on the validation run."
)
@click.option(
    "--config",
    "config_path",
    type=EXISTING_FILE,
    default=None,
    help="The starting twin config (geometry and every fixed parameter); default: the built-in twin.",
)
@click.option(
    "--free",
    multiple=True,
    type=click.Choice(FREEABLE),
    help=f"A parameter to estimate (repeat; default: {', '.join(FREE_BY_DEFAULT)}).",
)
@click.option("--fix", multiple=True, type=click.Choice(FREEABLE), help="Keep this parameter at its start.")
@click.option(
    "--iterations",
    type=click.IntRange(min=1),
    default=CalibrationSettings.iterations,
    show_default=True,
    help="Most twin runs of the least squares' own steps (Jacobians come on top).",
)
@click.option(
    "--tension-weight",
    type=click.FloatRange(min=0),
    default=CalibrationSettings.tension_weight,
    show_default=True,
    help="Weight of the tension residual relative to the positions' (0: positions only).",
)
@click.option(
    "--samples", type=click.IntRange(min=1), default=None, help="Calibrate on the run's first N samples."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the bootstrap.")
@executor_option
@workers_option
@click.option("--address", default=None, help="A Ray cluster to join (with --executor ray).")
@force_option
@json_option
def calibrate_command(
    recording, out, validation, model, config_path, free, fix, iterations, tension_weight, samples, seed,
    executor, workers, address, force, as_json,
) -> None:  # fmt: skip
    """Fit the twin's physical parameters to RECORDING (a `sysid collect` Parquet): delay, motor
    lag, stiffness, damping, tip mass, friction, pretension, each with a bootstrap interval."""
    from tdcr.plant.factory import twin_config_from
    from tdcr.sysid.calibrate import run_calibrate

    start = twin_config_from(config_path, needs="a calibration starts from a twin config")
    chosen = tuple(name for name in (free or FREE_BY_DEFAULT) if name not in fix)
    settings = CalibrationSettings(
        free=chosen, iterations=iterations, tension_weight=tension_weight, seed=seed
    )
    summary = run_calibrate(
        recording,
        out,
        start,
        settings,
        validation,
        model,
        executor=executor,
        workers=workers,
        address=address,
        force=force,
        progress=not as_json,
        samples=samples,
    )
    emit(summary, as_json)
