"""``tdcr experts``: target points and trajectory-optimised expert demonstrations on the model."""

from __future__ import annotations

import click

from tdcr.clitools import EXISTING_FILE, emit, force_option, json_option, out_option, refuse_existing
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS
from tdcr.experts.workflow import run_experts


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
