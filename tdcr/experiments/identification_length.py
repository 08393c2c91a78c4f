"""The identification-length study: how many plant samples a model-based controller costs.

Every *cell* (:mod:`tdcr.experiments.length_cells`) is one identification of the plant: an
excitation run of ``length`` samples (square or multisine, from an excitation seed),
repaired, analysed and identified as the pipeline does, then MPC on that model closed loop
on the plant (the local task's evaluator, the same score as a study's learning curves, and
the 12-goal step and skew-sine protocol), and optionally the APG sim expert trained on that
model, zero-shot on the plant. A killed study resumes inside a cell where it stopped, and a
finished cell (``cell.json``, written last) is read back. The cells run on the study's
executors (:mod:`tdcr.executors`); this module lays out the grid, runs it, and summarises it
over seeds.

What a controller costs is counted in plant samples from the first identification sample:
a cell's cost is its identification run. Its separate validation run (``validation_samples``)
and step run measure the model, as a study's evaluation episodes measure a policy, and are
not counted (the thesis counts its point the same way: 36,000 identification samples +
60,000 RL samples).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from tdcr.errors import TdcrError
from tdcr.executors import check_executor, worker_pool
from tdcr.experiments.length_cells import (
    CELL_RESULT,
    CELL_SPEC,
    MPC_FIGURES,
    LengthStudyConfig,
    cell_record,
    read_cell_result,
    run_cell,
)
from tdcr.experiments.runner import workers_for
from tdcr.experiments.statistics import bootstrap_ci
from tdcr.io import json_differences, load_json_object, write_json_atomic

STUDY_FILE = "identification_length.json"


def cell_specs(config: LengthStudyConfig, folder: Path) -> list[dict[str, Any]]:
    """One plain dict per (length, excitation, seed): what :func:`run_cell` needs, picklable."""
    settings = {k: v for k, v in config.to_dict().items() if k not in ("lengths", "excitations", "seeds")}
    return [
        {
            "length": length,
            "excitation": excitation,
            "seed": seed,
            **settings,
            "folder": str(Path(folder) / "cells" / f"{excitation}-{length}-seed{seed}"),
        }
        for length in config.lengths
        for excitation in config.excitations
        for seed in range(config.seeds)
    ]


def changed_cells(cells: list[dict[str, Any]]) -> dict[Path, list[str]]:
    """``cell_spec.json`` → differences, for every cell folder holding a cell started with other options."""
    changed = {}
    for cell in cells:
        path = Path(cell["folder"]) / CELL_SPEC
        if path.exists():
            differences = json_differences(load_json_object(path), cell_record(cell), "cell")
            if differences:
                changed[path] = differences
    return changed


def refuse_changed_cells(cells: list[dict[str, Any]]) -> None:
    """Refuse a study whose cell folders hold cells started with other options (naming the first)."""
    changed = changed_cells(cells)
    if changed:
        path, differences = next(iter(changed.items()))
        raise TdcrError(
            f"{path}: records a cell run with other options ({len(changed)} such cells): "
            f"{'; '.join(differences)}; repeat its options, or choose another --out"
        )


def finished_cells(cells: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """Index → result of every cell with a ``cell.json``, each checked (:func:`read_cell_result`)."""
    return {
        index: read_cell_result(Path(cell["folder"]) / CELL_RESULT, cell)
        for index, cell in enumerate(cells)
        if (Path(cell["folder"]) / CELL_RESULT).exists()
    }


def run_cells(
    cells: list[dict[str, Any]],
    finished: dict[int, dict[str, Any]],
    executor: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every cell not in ``finished`` on ``executor``, the longest identifications first (so
    that the last to finish are short ones); all results in input order."""
    check_executor(executor)
    results = dict(finished)
    pending = sorted((i for i in range(len(cells)) if i not in results), key=lambda i: -cells[i]["length"])
    bar = tqdm(total=len(cells), initial=len(results), desc="cells", unit="cell", disable=not progress)
    if pending:
        with worker_pool(executor, workers) as pool:
            for position, result in pool.unordered(run_cell, [cells[i] for i in pending]):
                results[pending[position]] = result
                bar.update(1)
    bar.close()
    return [results[i] for i in range(len(cells))]


def summarise_cells(results: list[dict[str, Any]], config: LengthStudyConfig) -> list[dict[str, Any]]:
    """Per (excitation, length): each figure's mean over the seeds with its 95 % bootstrap CI (the
    model's over the seeds whose free run did not diverge, ``narx_diverged`` counts the others;
    a cell the plant stopped is left out and listed in ``failed`` with its reason),
    and how many seeds met issue 28's targets: local ≤ 1 mm and skew RMS ≤ the lag bound + 0.7 mm,
    the bound of the shortest plant lag the longest identifications measure (the strictest: a
    multisine run's correlation peak sits a sample later than a square wave's)."""
    rng = np.random.default_rng(0)
    ran = [r for r in results if "failed" not in r]
    longest = max((r["length"] for r in ran), default=None)
    # the shortest lag the longest runs measure: the strictest bound (NaN where no cell ran)
    bound = float(min((r["mpc"]["lag_bound_rms_mm"] for r in ran if r["length"] == longest), default=np.nan))
    rows = []
    for excitation in config.excitations:
        for length in config.lengths:
            here = [r for r in results if r["length"] == length and r["excitation"] == excitation]
            cells = [r for r in here if "failed" not in r]
            row: dict[str, Any] = {"length": length, "excitation": excitation, "seeds": len(cells)}
            row["failed"] = {str(r["seed"]): r["failed"] for r in here if "failed" in r}
            row["lag_bound_rms_mm"] = bound
            if not cells:
                rows.append(row)
                continue
            figures = {f"mpc_{k}": [c["mpc"][k] for c in cells] for k in MPC_FIGURES}
            stable = [c["narx"] for c in cells if not c["narx"]["diverged"]]
            if stable:
                figures["narx_max_error_percent_of_range"] = [
                    max(narx["free_run_max_error_percent_of_range"].values()) for narx in stable
                ]
                figures["narx_free_run_rmse_mm"] = [
                    float(np.sqrt(np.mean(np.square(list(narx["free_run_rmse_mm"].values())))))
                    for narx in stable
                ]
            if all("sim_expert" in c for c in cells):
                for key in ("step_steady_state_error_mm", "skew_rms_error_mm"):
                    figures[f"sim_expert_{key}"] = [c["sim_expert"][key] for c in cells]
            for name, values in figures.items():
                row[name] = {"mean": float(np.mean(values)), "ci95": list(bootstrap_ci(values, np.mean, rng))}
            row["narx_diverged"] = len(cells) - len(stable)
            row["seeds_meeting_targets"] = sum(
                c["mpc"]["local_steady_state_error_mm"] <= 1.0
                and c["mpc"]["skew_rms_error_mm"] <= bound + 0.7
                for c in cells
            )
            row["safety_interventions"] = sum(c["mpc"]["safety_interventions"] for c in cells)
            rows.append(row)
    return rows


def run_length_study(
    config: LengthStudyConfig,
    folder: Path,
    learning: list[tuple[Path, int]] = (),
    executor: str = "local",
    workers: int | None = None,
    progress: bool = True,
    replace_changed: bool = False,
) -> dict[str, Any]:
    """Run (or finish) every cell, then write ``identification_length.json`` and the figure of
    controller error against total plant samples (with the learning curves of the study
    files in ``learning``: ``(study.json, identification samples of its warm-started arms)``).

    A cell folder holding a cell run with other options is refused, or with
    ``replace_changed`` (the pipeline's choice) deleted and run again."""
    from tdcr.experiments.length_plots import learning_curves, plot_total_samples

    workers = workers_for(config.plant, executor, workers)  # a bench's cells one after another
    folder = Path(folder)
    cells = cell_specs(config, folder)
    if not replace_changed:
        refuse_changed_cells(cells)
    for path in changed_cells(cells):
        shutil.rmtree(path.parent)
    check_executor(executor)
    curves = learning_curves(learning)  # every input read (and checked) before anything is written
    finished = finished_cells(cells)
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "study_config.json", config.to_dict())
    results = run_cells(cells, finished, executor, workers, progress)
    rows = summarise_cells(results, config)
    payload = {
        "config": config.to_dict(),
        "cost": "identification samples (validation and step runs measure the model and are not counted)",
        "rows": rows,
        "cells": results,
        "learning": curves,
        "plot": str(plot_total_samples(rows, curves, folder / "total_samples.png")),
    }
    write_json_atomic(folder / STUDY_FILE, payload)
    return payload
