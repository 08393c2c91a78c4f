"""Environment steps/s: model backend (single and vectorised) and plant backend (the twin).

Random actions; ``ReachEnv`` with a local task. The vectorised case is Gymnasium's
``SyncVectorEnv`` over 16 model envs (what SB3's DummyVecEnv does too). The batched env
(``BatchReachEnv``) steps N envs in one NumPy call, global task (auto-reset every
200 steps included), plain and randomised over a 3-model ensemble with delay and gain.

    python benchmarks/env_speed.py [--json] [--steps 4000]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from tdcr.clitools import emit
from tdcr.envs import GlobalTask, LocalTask, NarxBackend, PlantBackend, ReachEnv
from tdcr.envs.batched import BatchReachEnv
from tdcr.plant import MujocoTwin
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxStructure
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, 0.0, -185.0])


def thesis_sized(model: NarxModel) -> NarxModel:
    """The test model's behaviour does not matter for speed; use the thesis's structure."""
    from tdcr.sysid.network import NarxWeights

    structure = NarxStructure(n_inputs=model.structure.n_inputs, n_outputs=model.structure.n_outputs)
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


def batched_rate(n_envs: int, steps: int, members: list[NarxModel], randomised: bool) -> tuple[float, float]:
    """Env-steps per wall-clock second and per CPU second of this process (the machine is
    shared: the second is what one free core would give) of the batched env alone (random
    actions drawn beforehand)."""
    commands = np.array([(a, b) for a in (-6.0, 0.0, 6.0) for b in (-6.0, 0.0, 6.0)])
    task = GlobalTask(commands, np.column_stack([commands * 8, np.full(9, -185.0)]))
    extra = {"max_delay_steps": 2, "gain_spread": 0.1} if randomised else {}
    env = BatchReachEnv(members, task, n_envs, **extra)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, n_envs, 2))
    started, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        env.step(action)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    return steps * n_envs / wall, steps * n_envs / cpu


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
    ensemble = [thesis_sized(linear_narx(pole)) for pole in (0.7, 0.6, 0.5)]
    for n_envs in (1, 64, 1024):
        steps = max(400, args.steps * 4 // n_envs)  # at least two episodes (resets included)
        for name, members, randomised in (("", [model], False), ("_randomised", ensemble, True)):
            wall, cpu = batched_rate(n_envs, steps, members, randomised)
            results[f"batched{n_envs}{name}_env_steps_per_s"] = wall
            results[f"batched{n_envs}{name}_env_steps_per_cpu_s"] = cpu
    emit(results, args.json)


if __name__ == "__main__":
    main()
