"""MPC on the evaluation protocol: metrics, solve time per step, deadline misses.

Runs :func:`tdcr.policies.mpc.evaluate_mpc` on the model and on the default twin (through
the plant backend and its safety layer) over the 12-goal step and skew-sine references,
on one core (BLAS threads pinned to 1), and once more on the twin in the 40 Hz real-time
mode with a solve budget, counting missed deadlines and over-budget solves. Prints one JSON
object with the targets of the issue beside the figures, and the machine's load.

    python benchmarks/mpc.py --model runs/sysid/model.npz [--horizon 20] [--iterations 6]
        [--budget-ms 15] [--out runs/mpc-bench] [--no-realtime]

``--floor SWEEP_CSV`` prints instead what no controller can beat: for each of the protocol's
12 goals, its distance to the set of settled positions (the steady-state error floor), on the
model (a 201 × 201 grid of held commands) and on the twin (the ``tdcr plant sweep`` CSV,
interpolated cubically onto a 321 × 321 grid of commands).
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.interpolate import RegularGridInterpolator  # noqa: E402

from tdcr.control import MpcConfig  # noqa: E402
from tdcr.policies.mpc import evaluate_mpc  # noqa: E402
from tdcr.policies.setup import RunSpec, assemble  # noqa: E402
from tdcr.sysid.narx import BatchNarxSimulator, NarxModel, settled_history  # noqa: E402

TARGETS = {
    "plant_step_steady_state_error_mm": 2.0,
    "plant_skew_rms_error_mm": 4.0,
    "plant_step_oscillation_index_mm_s": 15.0,
    "solve_median_ms": 15.0,
    "solve_p99_ms": 25.0,
}


def machine() -> dict:
    """CPU model, core count and load average (the machine is shared)."""
    model = platform.processor()
    with contextlib.suppress(OSError, StopIteration):
        model = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    return {"cpu": model, "nproc": os.cpu_count(), "load_average": list(os.getloadavg())}


def distances_to(settled_mm: np.ndarray, goals_mm: np.ndarray) -> list[float]:
    """Per goal, the distance (mm) to the nearest settled position."""
    return np.linalg.norm(settled_mm[None] - goals_mm[:, None], axis=2).min(axis=1).tolist()


def model_limit(model: NarxModel) -> float:
    """The model's tendon limit (its input range, as the model env takes it)."""
    norm = model.normaliser
    return float(np.max(np.abs(np.concatenate([norm.u_min, norm.u_max]))))


def floors(model_path: Path, sweep_csv: Path) -> dict:
    """Steady-state error floors of the 12 protocol goals on the model and on the twin."""
    model = NarxModel.load(model_path)
    spec = RunSpec(backend="model", model_path=str(model_path), task="global")
    model_goals = np.array(assemble(spec).description["evaluation_goals_mm"])
    levels = np.linspace(-1, 1, 201) * model_limit(model)
    commands = np.array([(a, b) for a in levels for b in levels])
    seed_commands, seed_positions = settled_history(model, np.zeros(2), 120)
    simulator = BatchNarxSimulator(model, len(commands))
    simulator.reset(
        np.broadcast_to(seed_commands, (len(commands), *seed_commands.shape)),
        np.broadcast_to(seed_positions, (len(commands), *seed_positions.shape)),
    )
    for _ in range(200):
        settled = simulator.step(commands)
    table = np.genfromtxt(sweep_csv, delimiter=",", names=True)
    a, b = np.unique(table["a_mm"]), np.unique(table["b_mm"])
    positions = np.column_stack([table["x_mm"], table["y_mm"], table["z_mm"]]).reshape(len(a), len(b), 3)
    fine = np.linspace(a[0], a[-1], 321)
    grid = np.stack(np.meshgrid(fine, fine, indexing="ij"), axis=-1).reshape(-1, 2)
    twin_settled = RegularGridInterpolator((a, b), positions, method="cubic")(grid)
    twin_goals = np.array(
        assemble(RunSpec(backend="plant", task="global")).description["evaluation_goals_mm"]
    )
    result = {"model": distances_to(settled, model_goals), "twin": distances_to(twin_settled, twin_goals)}
    return {name: {"per_goal_mm": d, "mean_mm": float(np.mean(d))} for name, d in result.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/sysid/model.npz"))
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument(
        "--iterations",
        type=int,
        default=MpcConfig.iterations,
        help="Levenberg–Marquardt iterations per solve",
    )
    parser.add_argument("--budget-ms", type=float, default=15.0)
    parser.add_argument("--out", type=Path, default=Path("runs/mpc-bench"))
    parser.add_argument("--no-realtime", action="store_true", help="Skip the 40 Hz real-time run.")
    parser.add_argument(
        "--floor", type=Path, default=None, metavar="SWEEP_CSV", help="Print the floors only."
    )
    args = parser.parse_args()
    if args.floor is not None:
        print(json.dumps(floors(args.model, args.floor), indent=1))
        return
    config = MpcConfig(horizon=args.horizon, iterations=args.iterations)
    config = config.for_channels(NarxModel.load(args.model).channels)  # the weights it records
    started = time.perf_counter()
    payload: dict = {"machine_before": machine(), "config": config.to_dict()}
    for backend in ("model", "plant"):
        result = evaluate_mpc(args.model, config, backend, out=args.out / backend)
        payload[backend] = {name: result[name] for name in ("step", "skew")}
    if not args.no_realtime:
        budget = replace(config, budget_s=args.budget_ms / 1e3)
        result = evaluate_mpc(args.model, budget, "plant", out=args.out / "realtime", realtime=True)
        payload["plant_realtime"] = {name: result[name] for name in ("step", "skew")}
    plant = payload["plant"]
    figures = {
        "plant_step_steady_state_error_mm": plant["step"]["steady_state_error_mm"],
        "plant_skew_rms_error_mm": plant["skew"]["rms_error_mm"],
        "plant_step_oscillation_index_mm_s": plant["step"]["oscillation_index_mm_s"],
        "solve_median_ms": max(plant[r]["solve_median_ms"] for r in ("step", "skew")),
        "solve_p99_ms": max(plant[r]["solve_p99_ms"] for r in ("step", "skew")),
    }
    payload["targets"] = {
        name: {"measured": figures[name], "target": target, "met": figures[name] <= target}
        for name, target in TARGETS.items()
    }
    payload["machine_after"] = machine()
    payload["seconds"] = time.perf_counter() - started
    print(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
