"""Identifiability and speed of ``tdcr plant calibrate``: twins drawn around the defaults.

Each of ``--twins`` twins has the calibrated parameters drawn (seeded) from
:data:`tdcr.sysid.identifiability.DRAW_FACTORS` around the defaults, records a square-wave
identification run of ``--samples`` and a validation run, and is calibrated from the
defaults. Prints one JSON line per twin (each parameter's error against its tolerance, the
free-run RMSE on the validation run, wall time, twin runs) and a summary: how many twins met
every tolerance, the largest error per parameter, the wall time per calibration and the CPU.

    python benchmarks/calibration.py --twins 10 --samples 2000
    python benchmarks/calibration.py --twins 1 --samples 6000      # the 15-minute target
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from narx_fit import cpu_model

from tdcr.plant.config import TwinConfig
from tdcr.plant.twin import MujocoTwin
from tdcr.sysid.calibrate import run_calibrate
from tdcr.sysid.calibration import FREE_BY_DEFAULT, CalibrationSettings
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig
from tdcr.sysid.identifiability import TOLERANCES, drawn_twin, recovery


def one_twin(index: int, args: argparse.Namespace, folder: Path) -> dict:
    truth = drawn_twin(TwinConfig(seed=index), np.random.default_rng([args.seed, index]))
    runs = {}
    for kind, samples, seed in (("ident", args.samples, 1), ("validation", args.validation_samples, 2)):
        runs[kind] = folder / f"{kind}{index}.parquet"
        collect_run(MujocoTwin(truth), ExcitationConfig(kind="square", seed=seed), samples, runs[kind])
    began = time.monotonic()
    summary = run_calibrate(
        runs["ident"],
        folder / f"twin{index}.json",
        TwinConfig(),
        CalibrationSettings(free=tuple(args.free)),
        runs["validation"],
        workers=args.workers,
        progress=False,
    )
    table = recovery(truth, TwinConfig.load(folder / f"twin{index}.json"), args.free)
    return {
        "twin": index,
        "met": all(row["met"] for row in table.values()),
        "errors": {name: round(row["error"], 4) for name, row in table.items()},
        "validation_rmse_mm": summary["validation"]["calibrated_twin_rmse_mm"],
        "wall_s": round(time.monotonic() - began, 1),
        "twin_runs": summary["twin_runs"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--twins", type=int, default=10)
    parser.add_argument("--samples", type=int, default=2000, help="Identification run length (40 Hz).")
    parser.add_argument("--validation-samples", type=int, default=800)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--free", nargs="+", default=list(FREE_BY_DEFAULT), choices=list(TOLERANCES))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for index in range(args.twins):
            rows.append(one_twin(index, args, Path(folder)))
            print(json.dumps(rows[-1]), flush=True)
    walls = [row["wall_s"] for row in rows]
    print(
        json.dumps(
            {
                "twins": len(rows),
                "all_tolerances_met": sum(row["met"] for row in rows),
                "max_abs_error": {name: max(abs(row["errors"][name]) for row in rows) for name in args.free},
                "wall_s_median": float(np.median(walls)),
                "wall_s_max": max(walls),
                "samples": args.samples,
                "workers": args.workers,
                "cpu": cpu_model(),
            }
        )
    )


if __name__ == "__main__":
    main()
