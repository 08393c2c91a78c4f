"""``tdcr plant calibrate``: a recording in, the twin that replays it out (files to files).

Reads an excitation recording (``sysid collect``'s Parquet), checks it against the starting
twin config (same motors, tendons, outputs and rate), runs :class:`~tdcr.sysid.calibration.Calibration`
with twin runs on :mod:`tdcr.executors`, and writes

* ``OUT`` (e.g. ``twin.json``): the calibrated :class:`TwinConfig`, which every command takes
  with ``--config``;
* ``<OUT stem>.calibration.json``: each parameter's start, estimate, bootstrap standard
  deviation and 95 % interval, the delay profile, the fit's error on the recording and, with
  ``--validation``, the free-run error of the starting and the calibrated twin (and of a NARX
  model, ``--model``) on the validation run, on the same samples;
* ``<OUT stem>.calibration.png``: the validation run as recorded, replayed by the calibrated
  twin (and by the NARX model).

Resumable: every twin run is journaled in ``<OUT>.partial/`` as it finishes (the search is
deterministic, so a rerun after a kill replays the journal up to where it stopped and goes
on from there); the journal is removed when the result is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from tqdm import tqdm

from tdcr import __version__
from tdcr.errors import TdcrError
from tdcr.executors import check_executor, worker_pool
from tdcr.io import atomic_path, write_json_atomic
from tdcr.plant.config import TwinConfig
from tdcr.plant.mjcf import build_mjcf
from tdcr.plant.sections import twin_channels
from tdcr.plotting import new_figure, save_figure
from tdcr.sysid.calibration import Calibration, CalibrationSettings, Fit, Target
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import Recording, read_recording
from tdcr.sysid.replay import simulate, simulate_job
from tdcr.sysid.validate import require_same_channels


def calibration_paths(out: Path) -> dict[str, Path]:
    """The files a calibration to ``out`` writes, and its journal."""
    out = Path(out)
    stem = out.with_suffix("")
    return {
        "twin": out,
        "summary": Path(f"{stem}.calibration.json"),
        "figure": Path(f"{stem}.calibration.png"),
        "journal": Path(f"{out}.partial"),
    }


def target_of(recording: Recording, start: TwinConfig, source: Path | str) -> Target:
    """What the twin must replay of ``recording``; refused if the recording is not of a robot
    the starting config describes (other motors, tendons, outputs or rate)."""
    recording.check_signals(source)
    ours, theirs = twin_channels(start), recording.channels
    for kind in ("command_names", "output_names", "tendons"):
        if getattr(ours, kind) != getattr(theirs, kind):
            raise TdcrError(
                f"{source}: its {kind.split('_')[0].rstrip('s')}s are {list(getattr(theirs, kind))} but the "
                f"starting twin's are {list(getattr(ours, kind))}: give a --config of the recorded robot"
            )
    rate = recording.metadata.get("rate_hz")
    if rate is not None and abs(float(rate) - start.control_rate_hz) > 1e-9:
        raise TdcrError(
            f"{source}: recorded at {rate} Hz but the starting twin runs at {start.control_rate_hz} Hz: "
            "set control_rate_hz in the --config"
        )
    largest = float(np.max(np.abs(recording.commands_mm)))
    if largest > start.tendon_limit_mm + 1e-9:
        raise TdcrError(
            f"{source}: its commands reach {largest:.3g} mm, beyond the starting twin's tendon limit "
            f"±{start.tendon_limit_mm} mm (the replay would clip them): set tendon_limit_mm in the --config"
        )
    restarts = tuple(int(row) for row in recording.metadata.get("resumed_at", []))
    tensions = recording.tension_n if recording.tension_n.shape[1] else None
    return Target(recording.commands_mm, recording.positions_mm, recording.valid.copy(), tensions, restarts)


RECORDING_ARRAYS = (
    *("time_s", "commands_mm", "displacement_mm", "tension_n"),
    *("positions_mm", "valid", "repaired", "clipped"),
)
"""The per-sample arrays of a :class:`Recording`."""


def first_rows(recording: Recording, samples: int | None) -> Recording:
    """The run's first ``samples`` rows (all with ``None``); a resume seam past them is dropped."""
    if samples is None or samples >= len(recording):
        return recording
    if samples < 1:
        raise TdcrError(f"samples must be >= 1. Got {samples}")
    rows = slice(0, samples)
    arrays = {name: getattr(recording, name)[rows] for name in RECORDING_ARRAYS}
    seams = [row for row in recording.metadata.get("resumed_at", []) if row < samples]
    return dataclasses.replace(recording, **arrays, metadata={**recording.metadata, "resumed_at": seams})


class JournaledRuns:
    """Twin runs through a worker pool, each journaled in ``folder`` as it finishes and read
    back instead of rerun (the resume of a killed calibration). ``unordered(jobs)`` yields
    ``(index, result)`` as each job finishes (:meth:`tdcr.executors.WorkerPool.unordered`)."""

    def __init__(self, folder: Path, unordered: Callable[[list[dict]], Iterable[tuple[int, Any]]]) -> None:
        self.folder = Path(folder)
        self.unordered = unordered
        self.replayed = 0

    @staticmethod
    def key(job: dict) -> str:
        """What a twin run's result depends on: the twin's MJCF and config, the commands, the
        restarts, and the versions of tdcr and MuJoCo (a journal of other code is not replayed)."""
        config = TwinConfig.from_dict(job["config"])
        digest = hashlib.sha256(f"{__version__} {mujoco.__version__}".encode())
        digest.update(build_mjcf(config).encode())
        digest.update(json.dumps(job["config"], sort_keys=True).encode())
        digest.update(np.ascontiguousarray(job["commands_mm"], dtype=float).tobytes())
        digest.update(json.dumps(job["restarts"]).encode())
        return digest.hexdigest()[:32]

    def __call__(self, jobs: list[dict]) -> list:
        paths = [self.folder / f"{self.key(job)}.npz" for job in jobs]
        results: dict[int, Any] = {}
        for i, path in enumerate(paths):
            if path.exists():
                with np.load(path) as saved:
                    results[i] = None if bool(saved["diverged"]) else (saved["p"], saved["t"])
                self.replayed += 1
        missing = [i for i in range(len(jobs)) if i not in results]
        if missing:
            self.folder.mkdir(parents=True, exist_ok=True)
        for position, result in self.unordered([jobs[i] for i in missing]):
            index = missing[position]
            with atomic_path(paths[index]) as temporary, temporary.open("wb") as handle:
                arrays = {} if result is None else {"p": result[0], "t": result[1]}
                np.savez(handle, diverged=result is None, **arrays)
            results[index] = result
        return [results[i] for i in range(len(jobs))]


def free_run_errors(predicted: np.ndarray, measured: np.ndarray, rows: np.ndarray, names) -> dict[str, float]:
    """RMSE per output over ``rows`` (valid samples)."""
    error = predicted[rows] - measured[rows]
    return dict(zip(names, np.sqrt(np.mean(error**2, axis=0)).tolist(), strict=True))


def estimates(calibration: Calibration, fit: Fit, draws: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per free parameter: start, estimate, bootstrap std and 95 % interval."""
    config = calibration.config_at(fit.log_ratios)
    table = {}
    for name in calibration.settings.free:
        values = draws[name]
        table[name] = {
            "start": getattr(calibration.start, name),
            "estimate": getattr(config, name),
            "std": float(np.std(values)),
            "low": float(np.percentile(values, 2.5)),
            "high": float(np.percentile(values, 97.5)),
        }
    return table


def load_comparison_model(path: Path | None, validation: Recording | None, source) -> NarxModel | None:
    """The NARX model to compare on the validation run, checked against it before any work."""
    if path is None:
        return None
    if validation is None:
        raise TdcrError("--model needs --validation: the model is compared on the validation run")
    model = NarxModel.load(path)
    require_same_channels(model, validation, "validation")
    if not np.all(np.isfinite(validation.positions_mm[: model.structure.max_delay])):
        raise TdcrError(
            f"{source}: the model's first {model.structure.max_delay} samples are invalid: "
            "repair the run first (`tdcr sysid repair`)"
        )
    return model


def compare_on_validation(
    validation: Recording, start: TwinConfig, calibrated: TwinConfig, model: NarxModel | None, source
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Free-run errors of the starting and calibrated twins (and a NARX model) on the same
    valid samples of the validation run (after the model's seed samples); and the replays."""
    target = target_of(validation, calibrated, source)
    replays = {}
    for label, config in (("starting twin", start), ("calibrated twin", calibrated)):
        result = simulate(config, target.commands_mm, target.restarts)
        if result is None:
            raise TdcrError(f"the {label} diverged on the validation run: check the starting --config")
        replays[label] = result[0]
    first = 0
    if model is not None:
        first = model.structure.max_delay
        replays["NARX"] = model.free_run_mm(validation.commands_mm, validation.positions_mm[:first])
    rows = np.flatnonzero(validation.valid & (np.arange(len(validation)) >= first))
    names = twin_channels(calibrated).output_names
    errors = {
        f"{label.lower().replace(' ', '_')}_rmse_mm": free_run_errors(
            replay, validation.positions_mm, rows, names
        )
        for label, replay in replays.items()
    }
    return {**errors, "samples": len(rows), "first_sample": first}, replays


def plot_validation_replay(validation: Recording, replays: dict[str, np.ndarray], names, path: Path) -> Path:
    """The validation run as recorded and as each model replays it, a panel per output."""
    figure, axes = new_figure(len(names), 1, width_in=9, height_in=1 + 2 * len(names), squeeze=False)
    times = validation.time_s - validation.time_s[0]
    styles = {"starting twin": (":", 0.8), "calibrated twin": ("-", 0.9), "NARX": ("--", 0.8)}
    for i, (ax, name) in enumerate(zip(axes[:, 0], names, strict=True)):
        valid = validation.valid
        ax.plot(times[valid], validation.positions_mm[valid, i], ".", ms=1.5, color="k", label="recorded")
        for label, replay in replays.items():
            style, width = styles[label]
            ax.plot(times, replay[:, i], style, lw=width, label=label)
        ax.set_ylabel(f"{name} (mm)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncols=4)
    axes[0, 0].set_title("Validation run: recorded vs replayed from its commands")
    axes[-1, 0].set_xlabel("time (s)")
    return save_figure(figure, path)


def run_calibrate(
    recording_path: Path,
    out: Path,
    start: TwinConfig,
    settings: CalibrationSettings,
    validation_path: Path | None = None,
    model_path: Path | None = None,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    force: bool = False,
    progress: bool = True,
    samples: int | None = None,
) -> dict[str, Any]:
    """Calibrate ``start`` to the recording at ``recording_path`` (its first ``samples`` rows,
    ``None``: all); write the files of the module docstring and return the summary."""
    check_executor(executor)
    paths = calibration_paths(out)
    existing = [str(p) for key, p in paths.items() if key != "journal" and p.exists()]
    if existing and not force:
        raise FileExistsError(f"{existing[0]} exists: pass --force to overwrite it, or choose another --out")
    recording = first_rows(read_recording(recording_path), samples)
    target = target_of(recording, start, recording_path)
    validation = read_recording(validation_path) if validation_path is not None else None
    if validation is not None:
        target_of(validation, start, validation_path)
    model = load_comparison_model(model_path, validation, validation_path)
    workers = workers or os.cpu_count() or 1
    began = time.monotonic()
    bar = tqdm(desc="calibrate: twin runs", unit="run", disable=not progress)

    def counted(count: int) -> None:
        bar.update(count - bar.n)
        bar.set_postfix_str(f"{(time.monotonic() - began) / max(count, 1):.1f} s/run")

    try:
        with worker_pool(executor, workers, address) as pool:
            inline = executor == "local" and workers == 1  # no process to start for one worker
            runs = JournaledRuns(
                paths["journal"],
                (lambda jobs: enumerate(map(simulate_job, jobs)))
                if inline
                else (lambda jobs: pool.unordered(simulate_job, jobs)),
            )
            calibration = Calibration(start, target, settings, runs, counted)
            fit, profile = calibration.run()
    finally:
        bar.close()
    calibrated = calibration.config_at(fit.log_ratios)
    fitted = simulate(calibrated, target.commands_mm, target.restarts)
    if fitted is None:
        raise TdcrError("the calibrated twin diverges on the recording: check the starting --config")
    names = twin_channels(calibrated).output_names
    summary: dict[str, Any] = {
        "recording": str(recording_path),
        "samples": len(recording),
        "valid_samples": int(target.valid.sum()),
        "settings": settings.to_dict(),
        "estimates": estimates(calibration, fit, calibration.bootstrap(fit)),
        "cost": fit.cost,
        "convergence": fit.convergence,
        "delay_profile_cost": {str(delay): cost for delay, cost in profile.items()},
        "identification_rmse_mm": free_run_errors(
            fitted[0], target.positions_mm, np.flatnonzero(target.valid), names
        ),
        "twin_runs": calibration.evaluations,
        "twin_runs_replayed": runs.replayed,
        "wall_s": time.monotonic() - began,
        "twin": str(paths["twin"]),
    }
    if validation is not None:
        comparison, replays = compare_on_validation(validation, start, calibrated, model, validation_path)
        summary["validation"] = {"recording": str(validation_path), **comparison}
        plot_validation_replay(validation, replays, names, paths["figure"])
    else:
        paths["figure"].unlink(missing_ok=True)  # an earlier run's, of another validation
    calibrated.save(paths["twin"])
    write_json_atomic(paths["summary"], summary)
    shutil.rmtree(paths["journal"], ignore_errors=True)
    return summary
