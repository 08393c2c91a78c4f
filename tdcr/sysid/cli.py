"""``tdcr sysid ...``: collect → repair → analyze → identify → validate (thesis §3.3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    force_option,
    json_option,
    load_config,
    out_option,
    prepare_output,
    refuse_existing,
    seed_option,
)
from tdcr.io import write_json_atomic
from tdcr.plant.factory import build_plant


@click.group()
def sysid() -> None:
    """System identification: excitation runs, gap repair, correlation analysis, NARX fit and validation."""


def run_collect(
    config,
    folder: Path,
    samples: int,
    validation_samples: int,
    step_samples: int,
    excitation: str,
    seed: int,
    force: bool,
    resume: bool = False,
) -> dict[str, Any]:
    from tdcr.sysid.collect import collect_run
    from tdcr.sysid.excitation import ExcitationConfig
    from tdcr.sysid.recording import read_recording

    runs = {
        "identification": (ExcitationConfig(kind=excitation, seed=seed), samples),
        "validation": (ExcitationConfig(kind=excitation, seed=seed + 1), validation_samples),
        "step": (ExcitationConfig(kind="step", amplitude_mm=4.0, seed=seed), step_samples),
    }
    plant = build_plant(config)
    payload: dict[str, Any] = {}
    for kind, (signal, n) in runs.items():
        path = collect_run(
            plant, signal, n, folder / f"{kind}.parquet", kind=kind, force=force, progress=True, resume=resume
        )
        recording = read_recording(path)
        payload[kind] = {
            "file": str(path),
            "samples": len(recording),
            "resumed_at": recording.metadata.get("resumed_at", []),
            "invalid_fraction": float(1 - recording.valid.mean()),
            "clipped": int(recording.clipped.sum()),
        }
    config.save(folder / "config.json")
    return payload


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
    config = load_config(config_path, seed)
    folder = prepare_output(out, force or resume, "identification.parquet")
    emit(
        run_collect(
            config, folder, samples, validation_samples, step_samples, excitation, config.seed, force, resume
        ),
        as_json,
    )


def run_repair(source: Path, target: Path, max_invalid: float, force: bool) -> dict[str, Any]:
    from tdcr.sysid.figures import plot_reconstruction_check
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.repair import reconstruction_check, repair_recording

    recording = read_recording(source)
    repaired = repair_recording(recording, max_invalid_fraction=max_invalid)
    repaired.write(target, force=force)
    check = reconstruction_check(recording.positions_mm, recording.valid, np.random.default_rng(0))
    plot = plot_reconstruction_check(check, target.with_name(f"{target.stem}_reconstruction.png"))
    return {
        "source": str(source),
        "file": str(target),
        "complete": recording.complete,
        "invalid_fraction": float(1 - recording.valid.mean()),
        **repaired.metadata["repair"],
        "reconstruction_error_by_gap_length": check.figures(),
        "plot": str(plot),
    }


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


@sysid.command("recover")
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@json_option
def recover_command(recording, as_json) -> None:
    """Close the journal of a crashed run into RECORDING (marked incomplete)."""
    from tdcr.sysid.recording import recover

    recovered = recover(recording)
    emit({"file": str(recording), "samples": len(recovered), "complete": False}, as_json)


def run_analyze(source: Path, folder: Path, max_lag: int) -> dict[str, Any]:
    from tdcr.plant.figures import plot_cross_correlation
    from tdcr.sysid.analysis import correlation_analysis
    from tdcr.sysid.recording import read_recording

    result = correlation_analysis(read_recording(source), max_lag)
    folder.mkdir(parents=True, exist_ok=True)
    plot = plot_cross_correlation(result, folder / "correlation.png")
    lags = {f"{c}_to_{a}": result.peak_lag(i, j) for i, c in enumerate("AB") for j, a in enumerate("xyz")}
    first_zero = {axis: _first_crossing(result.autocorrelation[j]) for j, axis in enumerate("xyz")}
    payload = {"peak_lag_samples": lags, "autocorrelation_first_zero_lag": first_zero, "plot": str(plot)}
    write_json_atomic(folder / "correlation.json", payload)
    return payload


def _first_crossing(values: np.ndarray) -> int | None:
    below = np.nonzero(values <= 0)[0]
    return int(below[0]) if below.size else None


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


def run_identify(source: Path, target: Path, train_config) -> dict[str, Any]:
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.train import identify

    model = identify(read_recording(source), train_config, progress=True)
    model.save(target)
    meta = model.metadata
    return {
        "file": str(target),
        "parameters": model.structure.n_parameters,
        "seconds": meta["seconds"],
        "stage1_stop": meta["stage1"]["stop_reason"],
        "stage1_epochs": meta["stage1"]["epochs"],
        "stage2_stop": (meta["stage2"] or {}).get("stop_reason"),
        "stage2_epochs": (meta["stage2"] or {}).get("epochs", 0),
        "free_run_rmse_mm": {
            block: dict(zip("xyz", v, strict=True)) for block, v in meta["free_run_rmse_mm"].items()
        },
    }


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
    type=click.IntRange(min=1),
    default=10,
    show_default=True,
    help="Input and feedback delays 1..N.",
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
def identify_command(source, out, delays, hidden, br_epochs, lm_epochs, seed, force, as_json) -> None:
    """Fit the NARX model in two stages (series-parallel trainbr, then closed-loop trainlm)."""
    from tdcr.sysid.narx import NarxStructure
    from tdcr.sysid.train import TrainConfig

    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to overwrite it")
    structure = NarxStructure(tuple(range(1, delays + 1)), tuple(range(1, delays + 1)), hidden)
    config = TrainConfig(structure=structure, seed=seed, br_epochs=br_epochs, lm_epochs=lm_epochs)
    emit(run_identify(source, out, config), as_json)


def run_validate(model_path: Path, run: Path, step: Path | None, folder: Path) -> dict[str, Any]:
    from tdcr.sysid.figures import plot_step_comparison, plot_validation, plot_validation_errors
    from tdcr.sysid.narx import NarxModel
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.validate import step_comparison, validate

    model = NarxModel.load(model_path)
    validation = validate(model, _repaired(read_recording(run)))
    comparison = None if step is None else step_comparison(model, _repaired(read_recording(step)))
    folder.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "model": str(model_path),
        "run": str(run),
        **validation.figures(),
        "plots": {
            "validation": str(plot_validation(validation, folder / "validation.png")),
            "validation_errors": str(plot_validation_errors(validation, folder / "validation_errors.png")),
        },
    }
    if comparison is not None:
        payload["step_response"] = comparison.figures()
        payload["plots"]["step_response"] = str(
            plot_step_comparison(comparison, folder / "step_response.png")
        )
    write_json_atomic(folder / "validation.json", payload)
    return payload


def _repaired(recording):
    """Repair a run that still has invalid samples (validation runs are used as recorded)."""
    from tdcr.sysid.repair import repair_recording

    return recording if np.all(np.isfinite(recording.positions_mm)) else repair_recording(recording)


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
