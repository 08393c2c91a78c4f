"""Expert trajectories: all 243 as one batch vs one-by-one SciPy on a sample of pairs.

Both use L-BFGS-B with PyTorch gradients through the NARX free run and the same iteration
cap; the baseline solves each pair on its own (B = 1). Prints the batch wall time (goal ≤
60 s on 2 cores), the distribution of final tracking costs, and for the sampled pairs the
per-pair time and the cost difference.

    python benchmarks/experts_speed.py [--json] [--model runs/bench_narx/square/model.npz] [--sample 9]
        [--per-pair 3] [--max-iterations 60]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr.clitools import emit
from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.sysid.narx import NarxModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--model", type=Path, default=Path("runs/bench_narx/square/model.npz"))
    parser.add_argument("--sample", type=int, default=9, help="pairs solved one by one")
    parser.add_argument("--per-pair", type=int, default=ExpertConfig.per_pair, help="trajectories per pair")
    parser.add_argument(
        "--max-iterations",
        type=int,
        default=ExpertConfig.max_iterations,
        help="L-BFGS-B iterations per round",
    )
    args = parser.parse_args()
    model = NarxModel.load(args.model)
    config = ExpertConfig(per_pair=args.per_pair, max_iterations=args.max_iterations)
    started = time.perf_counter()
    batch = generate_experts(model, config)
    batch_seconds = time.perf_counter() - started
    rng = np.random.default_rng(0)
    sample = [(int(i) // 9, int(i) % 9) for i in rng.choice(81, args.sample, replace=False)]
    single_seconds, differences = [], []
    for start, goal in sample:
        started = time.perf_counter()
        alone = generate_experts(model, replace(config), pairs=[(start, goal)])
        single_seconds.append(time.perf_counter() - started)
        mine = (batch.start == start) & (batch.goal == goal)
        differences.append(float(np.mean(alone.tracking_cost - batch.tracking_cost[mine])))
    costs = batch.tracking_cost
    results = {
        "trajectories": len(batch),
        "batch_seconds": batch_seconds,
        "tracking_cost_percentiles_0_25_50_75_100": np.percentile(costs, [0, 25, 50, 75, 100]).tolist(),
        "one_by_one_seconds_per_pair": float(np.mean(single_seconds)),
        "one_by_one_extrapolated_seconds_81_pairs": float(np.mean(single_seconds) * 81),
        "one_by_one_minus_batch_cost_mean": float(np.mean(differences)),
    }
    emit(results, args.json)


if __name__ == "__main__":
    main()
