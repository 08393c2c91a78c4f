"""Soak: one hour of simulated plant time under random actions through the safety layer.

Drives ``SafePlant(MujocoTwin())`` with uniform random commands over ±8 mm (what SAC sends
before ``learning_starts``) for ``--steps`` tracker periods (144,000 × 25 ms = 1 h) and
reports:
  * memory: resident set size (RSS) at intervals and its growth after the first interval;
  * divergence: how many steps raised ``PlantDivergenceError`` (the twin is then reset);
  * safety: the interventions of the layer (clips, rate limits, safe stops);
  * tracker statistics: the measured fraction of invalid readings against the fraction the
    configured dropout model predicts for the motion that actually happened (the mean of
    ``dropout_probability`` over every reading, with its binomial standard error), for the
    whole run and per interval.

    python benchmarks/soak.py [--steps 144000] [--intervals 10] [--max-step-mm 16] [--seed 0]
"""

from __future__ import annotations

import argparse
import itertools
import math
import resource
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr.plant import MujocoTwin, PlantDivergenceError, TwinConfig
from tdcr.plant.safety import SafePlant, SafetyConfig
from tdcr.plant.tracker import dropout_probability


def rss_mib() -> float:
    """Current resident set size (MiB) from /proc; the peak from ``getrusage`` elsewhere."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def expected_dropout(twin: MujocoTwin) -> float:
    """The configured chance that the twin's latest reading was invalid, given its motion."""
    tip = twin.tip_position_mm()
    lateral = float(np.hypot(tip[0], tip[1]))
    return dropout_probability(twin.config.tracker, twin.last_acceleration_m_s2, lateral)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=144_000, help="tracker periods (144,000 = 1 h)")
    parser.add_argument("--intervals", type=int, default=10, help="RSS / dropout rows printed")
    parser.add_argument(
        "--max-step-mm", type=float, default=16.0, help="rate limit (16 = none, the env's default)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions")
    args = parser.parse_args()

    twin = MujocoTwin(TwinConfig())
    plant = SafePlant(twin, SafetyConfig(max_step_mm=args.max_step_mm))
    rng = np.random.default_rng(args.seed)
    limit = twin.config.tendon_limit_mm
    plant.reset()
    invalid = np.zeros(args.steps, dtype=bool)
    predicted = np.zeros(args.steps)
    divergences = 0
    bounds = np.linspace(0, args.steps, args.intervals + 1).round().astype(int)
    rows = []
    started = time.perf_counter()
    with tqdm(total=args.steps, unit="step", mininterval=2.0, desc="soak") as bar:
        for first, last in itertools.pairwise(bounds):
            for k in range(first, last):
                try:
                    reading = plant.step(rng.uniform(-limit, limit, 2))
                except PlantDivergenceError:
                    divergences += 1
                    reading = plant.reset()
                invalid[k] = not reading.valid
                predicted[k] = expected_dropout(twin)
                bar.update()
            rows.append((last, rss_mib(), invalid[first:last].mean(), predicted[first:last].mean()))
    wall = time.perf_counter() - started

    simulated_h = args.steps * twin.config.control_period_s / 3600
    speed = simulated_h * 3600 / wall
    print(f"{args.steps} steps = {simulated_h:.2f} h simulated in {wall:.0f} s ({speed:.0f}× real time)")
    print(f"{'step':>8}{'RSS MiB':>10}{'invalid %':>11}{'predicted %':>13}")
    for step, rss, measured, expected in rows:
        print(f"{step:>8}{rss:>10.1f}{100 * measured:>11.2f}{100 * expected:>13.2f}")
    growth = rows[-1][1] - rows[0][1]
    print(f"RSS growth after the first interval: {growth:+.1f} MiB ({rows[0][1]:.1f} → {rows[-1][1]:.1f})")
    print(f"divergences: {divergences}")
    print(f"safety interventions: {dict(plant.interventions)}")
    error = math.sqrt(np.sum(predicted * (1 - predicted))) / args.steps
    print(
        f"invalid readings: measured {100 * invalid.mean():.3f} %, predicted by the configured "
        f"model {100 * predicted.mean():.3f} % ± {100 * error:.3f} % (1 s.e.)"
    )


if __name__ == "__main__":
    main()
