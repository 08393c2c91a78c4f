"""SAC wall time per plant step (action + update) for each agent recipe, [64, 64] networks.

Measures ``model.learn`` on the NARX environment (its own cost, ~0.2 ms per step, is
included), after a warm-up past ``learning_starts``, with PyTorch's default thread count
and with one thread. Recipes: plain SAC at UTD 1 and 10, the warm-start arms' agents (RLPD:
mixed replay, LayerNorm critics, UTD 4; prior regularisation; DroQ: dropout + LayerNorm
critics, UTD 5) and sb3-contrib's CrossQ. The budget on the bench is 25 ms per tracker
period.

    python benchmarks/sac_speed.py [--json] [--steps 600] [--learning-starts 100]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.monitor import Monitor

from tdcr.clitools import emit
from tdcr.envs import ENV_ID, LocalTask, NarxBackend
from tdcr.policies.policy_file import save_actor_of
from tdcr.sac.config import SacConfig, WarmStartConfig
from tdcr.sac.learner import build_model
from tdcr.sac.replay import policy_transitions
from tdcr.sac.warm_setup import initialise
from tdcr.sysid.synthetic import linear_narx


def make_env() -> gym.Env:
    task = LocalTask(np.array([35.0, 0, -180]))
    return Monitor(gym.make(ENV_ID, backend=NarxBackend(linear_narx()), task=task))


def recipes(
    folder: Path, learning_starts: int = 100
) -> dict[str, tuple[SacConfig, WarmStartConfig, Path | None]]:
    """Name → (SAC config, warm start, init policy); prior data and policy written to ``folder``."""
    env = make_env()
    prior = folder / "prior.parquet"
    policy_transitions(lambda o: env.action_space.sample(), env, 5, 0).to_parquet(prior, {})
    init = save_actor_of(build_model(env, SacConfig(), WarmStartConfig()), folder / "init.pt")
    base = {"learning_starts": learning_starts}
    return {
        "sac_utd1": (SacConfig(**base), WarmStartConfig(), None),
        "sac_utd10": (SacConfig(gradient_steps=10, **base), WarmStartConfig(), None),
        "rlpd_utd4": (
            SacConfig(gradient_steps=4, **base),
            WarmStartConfig(prior_data=(str(prior),), critic_layer_norm=True),
            None,
        ),
        "prior_regularised_utd1": (SacConfig(**base), WarmStartConfig(prior_regularisation=1.0), init),
        "droq_utd5": (
            SacConfig(gradient_steps=5, **base),
            WarmStartConfig(critic_dropout=0.01, critic_layer_norm=True),
            None,
        ),
        "crossq_utd1": (SacConfig(algorithm="crossq", **base), WarmStartConfig(), None),
    }


def ms_per_step(
    config: SacConfig, warm: WarmStartConfig, init: Path | None, steps: int, threads: int
) -> float:
    torch.set_num_threads(threads)
    model = build_model(make_env(), config, warm)
    initialise(model, warm, init)
    model.learn(2 * config.learning_starts)  # past learning_starts: every step now updates
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return 1000 * (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--steps", type=int, default=600, help="timed plant steps per recipe")
    parser.add_argument(
        "--learning-starts", type=int, default=100, help="random steps first; twice this is the warm-up"
    )
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, (config, warm, init) in recipes(Path(folder), args.learning_starts).items():
            for threads in sorted({default_threads, 1}, reverse=True):
                results[f"{name}_threads{threads}_ms_per_step"] = ms_per_step(
                    config, warm, init, args.steps, threads
                )
    emit(results, args.json)


if __name__ == "__main__":
    main()
