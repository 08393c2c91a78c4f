"""MPC on the evaluation protocol (issue 14): metrics, solve time per step, deadline misses.

Runs :func:`tdcr.agents.mpc.evaluate_mpc` on the model and on the default twin (through
the plant backend and its safety layer) over the 12-goal step and skew-sine references,
on one core (BLAS threads pinned to 1), and once more on the twin in the 40 Hz real-time
mode with a solve budget, counting missed deadlines and over-budget solves. Prints one JSON
object with the targets of the issue beside the figures, and the machine's load.

    python benchmarks/mpc.py --model runs/sysid/model.npz [--horizon 20] [--budget-ms 15]
        [--out runs/mpc-bench] [--no-realtime]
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

from tdcr.agents.mpc import evaluate_mpc  # noqa: E402
from tdcr.control import MpcConfig  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/sysid/model.npz"))
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--budget-ms", type=float, default=15.0)
    parser.add_argument("--out", type=Path, default=Path("runs/mpc-bench"))
    parser.add_argument("--no-realtime", action="store_true", help="Skip the 40 Hz real-time run.")
    args = parser.parse_args()
    config = MpcConfig(horizon=args.horizon)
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
