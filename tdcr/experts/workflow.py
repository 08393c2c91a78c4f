"""Expert generation as a workflow: ``tdcr experts`` and the pipeline's experts stage.

:func:`run_experts` goes from a model file to ``experts.npz``, its plots and the JSON
payload the command prints; the command line (:mod:`tdcr.experts.cli`) only parses options.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from tdcr.io import write_json_atomic


def read_sweep(path: Path) -> np.ndarray:
    """Positions (mm) from a ``tdcr plant sweep`` CSV."""
    with Path(path).open() as stream:
        return np.array(
            [[float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])] for r in csv.DictReader(stream)]
        )


def run_experts(model_path: Path, folder: Path, config, sweep: Path | None) -> dict:
    from tdcr.experts.figures import plot_pair, plot_points
    from tdcr.experts.trajectories import generate_experts
    from tdcr.sysid.narx import NarxModel

    model = NarxModel.load(model_path)  # a bad model file is refused before anything is made
    experts = generate_experts(model, config)
    experts.metadata["model"] = str(model_path)
    folder.mkdir(parents=True, exist_ok=True)
    experts.save(folder / "experts.npz")
    plant_points = read_sweep(sweep) if sweep else None
    far = int(np.argmax(np.linalg.norm(experts.points_mm - experts.points_mm[0], axis=1)))
    plots = {
        "points": str(plot_points(experts, folder / "points.png", plant_points)),
        "pair": str(plot_pair(experts, 0, far, folder / "trajectories.png")),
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
