"""Expert generation as a workflow: ``tdcr experts`` and the pipeline's experts stage.

:func:`run_experts` goes from a model file to ``experts.npz``, its plots and the JSON
payload the command prints; the command line (:mod:`tdcr.experts.cli`) only parses options.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from tdcr.errors import TdcrError
from tdcr.io import write_json_atomic
from tdcr.plant.sweep import sweep_columns

REWRITE = "write one with `tdcr plant sweep`"


def read_sweep(path: Path, output_names: tuple[str, ...]) -> np.ndarray:
    """Positions (mm) of the outputs ``output_names`` (the endoscope's x, y, z) from a ``tdcr
    plant sweep`` CSV: at least one row, finite values; a file that is not one is refused
    naming it."""
    columns = sweep_columns((), output_names)[: len(output_names)]
    try:
        with Path(path).open(newline="") as stream:
            rows = list(csv.DictReader(stream))
        positions = np.array([[float(row[axis]) for axis in columns] for row in rows], dtype=float)
    except (UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError) as error:
        raise TdcrError(
            f"{path}: not a sweep CSV with columns {list(columns)} of numbers ({type(error).__name__}: "
            f"{error}); {REWRITE}"
        ) from None
    if positions.ndim != 2 or len(positions) == 0 or not np.all(np.isfinite(positions)):
        raise TdcrError(f"{path}: a sweep CSV needs at least one row of finite positions; {REWRITE}")
    return positions


def run_experts(model_path: Path, folder: Path, config, sweep: Path | None) -> dict:
    from tdcr.experts.figures import plot_pair, plot_points
    from tdcr.experts.trajectories import generate_experts
    from tdcr.sysid.narx import NarxModel

    model = NarxModel.load(model_path)  # bad inputs are refused before anything is made
    goal_names = model.channels.output_names[: model.channels.goal_width]
    plant_points = read_sweep(sweep, goal_names) if sweep else None
    experts = generate_experts(model, config)
    experts.metadata["model"] = str(model_path)
    folder.mkdir(parents=True, exist_ok=True)
    experts.save(folder / "experts.npz")
    tip = experts.points_mm[:, : len(goal_names)]
    far = int(np.argmax(np.linalg.norm(tip - tip[0], axis=1)))
    plots = {
        "points": str(plot_points(experts, folder / "points.png", goal_names, plant_points)),
        "pair": str(plot_pair(experts, 0, far, folder / "trajectories.png", goal_names)),
    }
    costs = experts.tracking_cost
    payload = {
        "file": str(folder / "experts.npz"),
        "trajectories": len(experts),
        "seconds": experts.metadata["seconds"],
        "iterations_per_round": experts.metadata["iterations_per_round"],
        "tracking_cost": {
            "min": float(costs.min()),
            "median": float(np.median(costs)),
            "max": float(costs.max()),
        },
        "mean_diversity": float(experts.diversity.mean()),
        "points_mm": experts.points_mm.tolist(),
        "plots": plots,
    }
    write_json_atomic(folder / "experts.json", payload)
    return payload
