"""System identification as workflows: the steps of ``tdcr sysid ...`` and the pipeline's sysid stages.

Each function runs one step from files to files and returns the JSON payload the command
prints; the command line (:mod:`tdcr.sysid.cli`) only parses options and calls one of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tdcr.errors import about_file
from tdcr.io import write_json_atomic
from tdcr.plant.factory import build_plant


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


def run_repair(source: Path, target: Path, max_invalid: float, force: bool) -> dict[str, Any]:
    from tdcr.sysid.figures import plot_reconstruction_check
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.repair import reconstruction_check, repair_recording

    with about_file(source):
        recording = read_recording(source)
        repaired = repair_recording(recording, max_invalid_fraction=max_invalid)
        check = reconstruction_check(recording.positions_mm, recording.valid, np.random.default_rng(0))
    repaired.write(target, force=force)
    plot = plot_reconstruction_check(check, target.with_name(f"{target.stem}_reconstruction.png"))
    return {
        "source": str(source),
        "file": str(target),
        "complete": recording.complete,
        "invalid_fraction": float(1 - recording.valid.mean()),
        **repaired.metadata["repair"],
        "reconstruction_error_by_gap_length": check.metrics(),
        "plot": str(plot),
    }


def run_analyze(source: Path, folder: Path, max_lag: int) -> dict[str, Any]:
    from tdcr.plant.figures import plot_cross_correlation
    from tdcr.sysid.analysis import choose_delays, correlation_analysis
    from tdcr.sysid.recording import read_recording

    with about_file(source):
        result = correlation_analysis(read_recording(source), max_lag)
    folder.mkdir(parents=True, exist_ok=True)
    plot = plot_cross_correlation(result, folder / "correlation.png")
    first_zero = {
        name: _first_crossing(result.autocorrelation[j]) for j, name in enumerate(result.output_names)
    }
    payload = {
        "peak_lag_samples": result.peak_lags(),
        "plant_lag_samples": result.plant_lag(),
        "plant_lag_pair": result.plant_lag_pair(),
        "autocorrelation_first_zero_lag": first_zero,
        "suggested_delays": choose_delays(result).to_dict(),
        "plot": str(plot),
    }
    write_json_atomic(folder / "correlation.json", payload)
    return payload


def run_choose_delays(source: Path, max_lag: int):
    """The :class:`~tdcr.sysid.analysis.DelayChoice` for the recording at ``source`` (repaired
    in memory if it has gaps; the lag window shortened to fit a short run)."""
    from tdcr.sysid.analysis import choose_delays, correlation_analysis
    from tdcr.sysid.recording import read_recording

    with about_file(source):
        recording = _repaired(read_recording(source))
        return choose_delays(correlation_analysis(recording, min(max_lag, (len(recording) - 1) // 2)))


def _first_crossing(values: np.ndarray) -> int | None:
    below = np.nonzero(values <= 0)[0]
    return int(below[0]) if below.size else None


def run_identify(source: Path, target: Path, train_config) -> dict[str, Any]:
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.train import identify

    with about_file(source):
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
            block: dict(zip(model.channels.output_names, v, strict=True))
            for block, v in meta["free_run_rmse_mm"].items()
        },
        "delays": {
            "input": list(model.structure.input_delays),
            "feedback": list(model.structure.feedback_delays),
        },
    }


def run_validate(model_path: Path, run: Path, step: Path | None, folder: Path) -> dict[str, Any]:
    from tdcr.sysid.figures import plot_step_comparison, plot_validation, plot_validation_errors
    from tdcr.sysid.narx import NarxModel
    from tdcr.sysid.recording import read_recording
    from tdcr.sysid.validate import step_comparison, validate

    model = NarxModel.load(model_path)
    with about_file(run):
        validation = validate(model, _repaired(read_recording(run)))
    with about_file(step):
        comparison = None if step is None else step_comparison(model, _repaired(read_recording(step)))
    folder.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "model": str(model_path),
        "run": str(run),
        **validation.metrics(),
        "plots": {
            "validation": str(plot_validation(validation, folder / "validation.png")),
            "validation_errors": str(plot_validation_errors(validation, folder / "validation_errors.png")),
        },
    }
    if comparison is not None:
        payload["step_response"] = comparison.metrics()
        payload["plots"]["step_response"] = str(
            plot_step_comparison(comparison, folder / "step_response.png")
        )
    write_json_atomic(folder / "validation.json", payload)
    return payload


def _repaired(recording):
    """Repair a run that still has invalid samples (validation runs are used as recorded)."""
    from tdcr.sysid.repair import repair_recording

    return recording if np.all(np.isfinite(recording.positions_mm)) else repair_recording(recording)
