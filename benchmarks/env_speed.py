"""Environment steps/s: model backend (single and vectorised) and plant backend (the twin).

Random actions; ``ReachEnv`` with a local task. The vectorised case is Gymnasium's
``SyncVectorEnv`` over 16 model envs (what SB3's DummyVecEnv does too).

    python benchmarks/env_speed.py [--json] [--steps 4000]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from tdcr.clitools import emit
from tdcr.envs import LocalTask, NarxBackend, PlantBackend, ReachEnv
from tdcr.plant import MujocoTwin
from tdcr.sysid.narx import NarxModel, NarxStructure
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, 0.0, -185.0])


def thesis_sized(model: NarxModel) -> NarxModel:
    """The test model's behaviour does not matter for speed; use the thesis's structure."""
    from tdcr.sysid.narx import NarxWeights

    structure = NarxStructure()
    weights = NarxWeights.initial(structure, np.random.default_rng(0))
    weights.w1[:, 20:] *= 0.2
    return NarxModel(structure, model.normaliser, weights, model.metadata)


def rate(env: gym.Env, steps: int) -> float:
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2))
    started = time.perf_counter()
    for action in actions:
        env.step(action)
    return steps / (time.perf_counter() - started)


def vector_rate(n_envs: int, steps: int, model: NarxModel) -> float:
    envs = gym.vector.SyncVectorEnv(
        [lambda: ReachEnv(NarxBackend(model), LocalTask(GOAL)) for _ in range(n_envs)]
    )
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_envs, 2))
    started = time.perf_counter()
    for action in actions:
        envs.step(action)
    return steps * n_envs / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()
    model = thesis_sized(linear_narx())
    results = {
        "model_single_steps_per_s": rate(ReachEnv(NarxBackend(model), LocalTask(GOAL)), args.steps),
        "model_vector16_env_steps_per_s": vector_rate(16, args.steps // 16, model),
        "plant_twin_steps_per_s": rate(
            ReachEnv(PlantBackend(MujocoTwin()), LocalTask(GOAL)), args.steps // 4
        ),
    }
    emit(results, args.json)


if __name__ == "__main__":
    main()
