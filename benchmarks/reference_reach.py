"""How much of the 12-goal protocol's reference the twin can reach, and the lag bound of what it can.

The protocol's lag bound (:func:`tdcr.apg.sim_expert.lag_bound`) scores a tip that follows the
reference exactly, ``--lag-steps`` late; it assumes every point of the reference is one the tip
can be held at. Along the skew sine between two goals that need not hold (the straight line
between two settled tips leaves the bent volume the tips form). This script measures it: at
every ``--every``-th sample of the reference, the reach floor (:func:`tdcr.plant.reach.reach_floor`:
the closest settled tip, each hold ``--hold-s`` from a tension reset of a fresh twin), searched
on the twin from the optimum of a surrogate (linear interpolation of the settled tips over a
grid of ``--grid`` commands per motor), ``--evaluations`` holds of Nelder–Mead each. Between
those samples the reachable path is interpolated linearly. It prints the floor's RMS over the
reference, its largest value, the share of samples more than 0.5 mm out of reach, the protocol's
lag bound and the **reach-and-lag bound** (a tip that follows the reachable path exactly,
``--lag-steps`` late), the machine, and with ``--plot`` draws the reference, the reachable path
and the floor.

    python benchmarks/reference_reach.py [--config examples/two_section.json] [--reference skew]
        [--grid 7] [--every 20] [--evaluations 30] [--hold-s 3] [--lag-steps 11] [--workers 2]
        [--plot reach.png]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import minimize

from tdcr.apg.sim_expert import lag_bound
from tdcr.plant import TwinConfig
from tdcr.plant.reach import command_grid, reach_floor
from tdcr.plant.sections import twin_channels
from tdcr.plant.twin import settled_positions_mm
from tdcr.policies.protocol import protocol_reference
from tdcr.policies.setup import RunSpec, assemble

OUT_OF_REACH_MM = 0.5
"""A sample counts as out of reach when its floor exceeds this (five times the tracker's noise)."""


def settled_grid(twin: TwinConfig, points_per_motor: int, hold_s: float, workers: int) -> np.ndarray:
    """The settled tracked coordinates at every point of :func:`~tdcr.plant.reach.command_grid`."""
    limit, motors = twin.tendon_limit_mm, twin_channels(twin).n_commands
    commands = [tuple(float(v) * limit for v in row) for row in command_grid(motors, points_per_motor)]
    with ProcessPoolExecutor(workers) as pool:
        settled = list(pool.map(partial(settled_positions_mm, twin, hold_s=hold_s), commands, chunksize=32))
    return np.array(settled)


def surrogate_start(
    surrogate: RegularGridInterpolator, grid: np.ndarray, tips: np.ndarray, goal: np.ndarray
) -> np.ndarray:
    """The command (fractions) closest to ``goal`` on the interpolated settled tips: L-BFGS-B
    from the three nearest grid points, the best kept."""

    def squared(fraction: np.ndarray) -> float:
        return float(((surrogate(fraction[None])[0] - goal) ** 2).sum())

    nearest = np.argsort(np.linalg.norm(tips - goal, axis=1))[:3]
    bounds = [(-1.0, 1.0)] * grid.shape[1]
    found = [minimize(squared, grid[k], method="L-BFGS-B", bounds=bounds) for k in nearest]
    return min(found, key=lambda result: result.fun).x


def plot_reach(reference: np.ndarray, reachable: np.ndarray, floors: np.ndarray, names, path: Path) -> None:
    """Each tip coordinate's reference and reachable path, and the distance between them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seconds = np.arange(len(reference)) / TwinConfig().control_rate_hz
    figure, axes = plt.subplots(len(names) + 1, 1, sharex=True, figsize=(8, 2 * (len(names) + 1)))
    for k, name in enumerate(names):
        axes[k].plot(seconds, reference[:, k], "k--", lw=0.8, label="reference")
        axes[k].plot(seconds, reachable[:, k], lw=1.0, label="closest settled tip")
        axes[k].set_ylabel(f"{name} (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].plot(seconds, floors, color="C3")
    axes[-1].set_ylabel("out of reach (mm)")
    axes[-1].set_xlabel("time (s)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, help="JSON of TwinConfig fields (default: the built-in twin)")
    parser.add_argument("--reference", choices=("skew", "step"), default="skew")
    parser.add_argument("--grid", type=int, default=7, help="surrogate grid points per motor")
    parser.add_argument("--every", type=int, default=20, help="reference samples between reach floors")
    parser.add_argument("--evaluations", type=int, default=30, help="twin holds of each floor's search")
    parser.add_argument("--hold-s", type=float, default=3.0, help="each hold (s)")
    parser.add_argument("--lag-steps", type=int, default=11, help="the plant's lag (samples; both twins' 11)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--plot", type=Path, help="figure of the reference and its reachable path")
    args = parser.parse_args()
    started = time.perf_counter()
    twin = TwinConfig.from_dict(json.loads(args.config.read_text())) if args.config else TwinConfig()
    assembled = assemble(RunSpec(backend="plant", twin_config=twin.to_dict(), task="global"))
    reference = protocol_reference(assembled, args.reference)
    width = reference.shape[1]
    axis = np.linspace(-1.0, 1.0, args.grid)
    grid = command_grid(twin_channels(twin).n_commands, args.grid)
    tips = settled_grid(twin, args.grid, args.hold_s, args.workers)[:, :width]
    surrogate = RegularGridInterpolator(
        (axis,) * grid.shape[1], tips.reshape(*(args.grid,) * grid.shape[1], width)
    )
    samples = np.unique(np.append(np.arange(0, len(reference), args.every), len(reference) - 1))
    starts = [surrogate_start(surrogate, grid, tips, reference[k]) for k in samples]
    search = partial(reach_floor, twin, hold_s=args.hold_s, evaluations=args.evaluations)
    with ProcessPoolExecutor(args.workers) as pool:
        found = list(pool.map(floor_from, [search] * len(samples), reference[samples], starts))
    print(f"{len(samples)} reach floors in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    settled = np.array([f["settled_mm"][:width] for f in found])
    reachable = np.column_stack(
        [np.interp(np.arange(len(reference)), samples, settled[:, k]) for k in range(width)]
    )
    floors = np.linalg.norm(reference - reachable, axis=1)
    reach_lag = lag_bound(reference, args.lag_steps, followed_mm=reachable)
    names = twin_channels(twin).output_names[:width]
    if args.plot:
        plot_reach(reference, reachable, floors, names, args.plot)
    sampled_floors = np.array([f["floor_mm"] for f in found])
    print(
        json.dumps(
            {
                "config": str(args.config) if args.config else None,
                "reference": args.reference,
                "samples": len(samples),
                "reach_rms_mm": float(np.sqrt((floors**2).mean())),
                "reach_max_mm": float(sampled_floors.max()),
                "out_of_reach_share": float((sampled_floors > OUT_OF_REACH_MM).mean()),
                "lag_steps": args.lag_steps,
                "lag_bound_rms_mm": lag_bound(reference, args.lag_steps)["rms_error_mm"],
                "reach_lag_bound_rms_mm": reach_lag["rms_error_mm"],
                "floors": [
                    {"sample": int(k), "goal_mm": reference[k].tolist(), **f}
                    for k, f in zip(samples, found, strict=True)
                ],
                "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
                "wall_s": time.perf_counter() - started,
            },
            indent=1,
        )
    )


def floor_from(search, goal: np.ndarray, start: np.ndarray) -> dict:
    """One reach floor of ``goal`` from ``start`` (a module-level function: the pool pickles it)."""
    return search(goal, initial=start[None])


if __name__ == "__main__":
    main()
