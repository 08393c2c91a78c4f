"""``tdcr experts``: target points and trajectory-optimised expert demonstrations on the model."""

from __future__ import annotations

import csv
from pathlib import Path

import click
import numpy as np

from tdcr.clitools import EXISTING_FILE, emit, force_option, json_option, out_option, refuse_existing
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS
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


@click.command("experts")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True)
@out_option("runs/experts")
@click.option(
    "--grid", type=click.IntRange(min=1), default=GRID_POINTS, show_default=True, help="Points per axis."
)
@click.option(
    "--extent",
    type=click.FloatRange(0, 1, min_open=True),
    default=GRID_EXTENT,
    show_default=True,
    help="Fraction of the tendon limit the point grid spans.",
)
@click.option(
    "--horizon", type=click.IntRange(min=1), default=40, show_default=True, help="Steps per trajectory."
)
@click.option("--per-pair", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--alpha", type=click.FloatRange(min=0), default=1.0, show_default=True, help="Diversity cap.")
@click.option(
    "--max-iterations",
    type=click.IntRange(min=1),
    default=60,
    show_default=True,
    help="L-BFGS-B iterations per round (capped on purpose).",
)
@click.option(
    "--sweep",
    type=EXISTING_FILE,
    default=None,
    help="A `tdcr plant sweep` CSV to draw the plant's steady states under the points.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@force_option
@json_option
def experts(
    model_path, out, grid, extent, horizon, per_pair, alpha, max_iterations, sweep, seed, force, as_json
) -> None:
    """Expert trajectories between model steady states by optimisation through the NARX (figs. 3.10, 4.5)."""
    from tdcr.experts.trajectories import ExpertConfig

    folder = refuse_existing(out, force, "experts.npz")
    config = ExpertConfig(
        grid=grid,
        extent=extent,
        horizon=horizon,
        per_pair=per_pair,
        alpha=alpha,
        max_iterations=max_iterations,
        seed=seed,
    )
    emit(run_experts(model_path, folder, config, sweep), as_json)
