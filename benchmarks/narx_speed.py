"""NARX simulation speed: steps/s for one environment and env-steps/s batched.

Goals: ≥ 100k steps/s single, ≥ 5M env-steps/s batched (1,024+ envs). Uses a model with
the thesis's structure (delays 1..10, 20 hidden units); weights do not change the cost.

    python benchmarks/narx_speed.py [--json] [--model runs/sysid/model.npz]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from tdcr.clitools import emit
from tdcr.sysid.narx import BatchNarxSimulator, NarxModel, NarxSimulator
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser


def default_model() -> NarxModel:
    structure = NarxStructure(n_inputs=2, n_outputs=3)
    weights = NarxWeights.initial(structure, np.random.default_rng(0))
    weights.w1[:, 20:] *= 0.2
    norm = Normaliser(
        np.full(2, -8.0), np.full(2, 8.0), np.array([-70, -70, -200.0]), np.array([70, 70, -160.0])
    )
    return NarxModel(structure, norm, weights)


def single_rate(model: NarxModel, steps: int) -> float:
    simulator = NarxSimulator(model)
    n = model.structure.max_delay
    simulator.reset(np.zeros((n - 1, 2)), np.tile([0.0, 0.0, -200.0], (n, 1)))
    commands = np.random.default_rng(1).uniform(-8, 8, (steps, 2))
    started = time.perf_counter()
    for command in commands:
        simulator.step(command)
    return steps / (time.perf_counter() - started)


def batch_rate(model: NarxModel, n_envs: int, steps: int) -> float:
    simulator = BatchNarxSimulator(model, n_envs)
    n = model.structure.max_delay
    simulator.reset(np.zeros((n_envs, n - 1, 2)), np.tile([0.0, 0.0, -200.0], (n_envs, n, 1)))
    commands = np.random.default_rng(2).uniform(-8, 8, (steps, n_envs, 2))
    started = time.perf_counter()
    for command in commands:
        simulator.step(command)
    return n_envs * steps / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--model", type=Path, default=None, help="a model file (default: random weights)")
    parser.add_argument("--steps", type=int, default=50_000)
    args = parser.parse_args()
    model = NarxModel.load(args.model) if args.model else default_model()
    results = {"single_steps_per_s": max(single_rate(model, args.steps) for _ in range(3))}
    for n_envs in (1024, 4096):
        results[f"batch_{n_envs}_env_steps_per_s"] = max(batch_rate(model, n_envs, 200) for _ in range(3))
    emit(results, args.json)


if __name__ == "__main__":
    main()
