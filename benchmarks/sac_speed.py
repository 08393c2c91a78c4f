"""SAC wall time per plant step (action + update) at UTD 1 and UTD 10, [64, 64] networks.

Measures ``model.learn`` on the NARX environment (its own cost, ~0.2 ms per step, is
included), after a warm-up past ``learning_starts``, with PyTorch's default thread count
and with one thread. The budget on the bench is 25 ms per tracker period.

    python benchmarks/sac_speed.py [--json] [--steps 600]
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.monitor import Monitor

from tdcr.agents.config import SacConfig
from tdcr.agents.sac import TdcrSAC
from tdcr.envs import ENV_ID, LocalTask, NarxBackend
from tdcr.sysid.synthetic import linear_narx


def ms_per_step(utd: int, steps: int, threads: int) -> float:
    torch.set_num_threads(threads)
    env = Monitor(
        gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=LocalTask(np.array([35.0, 0, -180])))
    )
    model = TdcrSAC("MlpPolicy", env, **SacConfig(gradient_steps=utd, learning_starts=100).sb3_kwargs())
    model.learn(200)  # past learning_starts: every step now updates
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return 1000 * (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--steps", type=int, default=600)
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    results = {}
    for threads in sorted({default_threads, 1}, reverse=True):
        for utd in (1, 10):
            results[f"utd{utd}_threads{threads}_ms_per_step"] = ms_per_step(utd, args.steps, threads)
    if args.json:
        print(json.dumps(results))
        return
    for name, value in results.items():
        print(f"{name:<32}{value:>8.2f} ms   (budget 25 ms)")


if __name__ == "__main__":
    main()
