"""Learners for the sim expert compared: wall time, score on the model, zero-shot on the twin.

* ``apg``: analytic policy gradients through the NARX model (``tdcr.apg.learner``);
* ``sac``: SB3 SAC on the batched env (``BatchReachEnv``), the FastSAC recipe: hundreds of
  envs, a few updates per vector step, batches in the thousands.

Both write the policy file and ``sim_expert.json`` (model step/skew rollouts, zero-shot plant
rollouts, lag bound) through ``tdcr.apg.sim_expert.finish_sim_expert``.

    python benchmarks/sim_expert_learners.py --model runs/sysid/model.npz --learner apg --out runs/cmp/apg
    python benchmarks/sim_expert_learners.py --model runs/sysid/model.npz --learner sac --out runs/cmp/sac
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from stable_baselines3 import SAC

from tdcr.apg.config import ApgConfig
from tdcr.apg.sim_expert import finish_sim_expert, nominal_spec, train_apg_sim_expert
from tdcr.clitools import emit
from tdcr.envs.batched import BatchReachEnv
from tdcr.plant import TwinConfig
from tdcr.policies.policy_file import PolicyFile, save_actor_of
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sysid.narx import NarxModel


def train_batched_sac(spec: RunSpec, folder: Path, n_envs: int, vector_steps: int, seed: int) -> dict:
    """SAC on ``n_envs`` batched model envs for ``vector_steps`` vector steps, 2 updates of
    batch 2,048 per vector step; evaluated once at the end; then the sim expert's rollouts."""
    torch.set_num_threads(1)
    plain = assemble(nominal_spec(spec))
    members = [NarxModel.load(Path(p)) for p in (spec.model_path, *spec.ensemble_paths)]
    env = BatchReachEnv(
        members,
        plain.env.unwrapped.task,
        n_envs,
        max_delay_steps=spec.randomise_delay_steps,
        gain_spread=spec.randomise_gain,
        seed=seed,
        randomisation_seed=seed,
    )
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [64, 64]},
        batch_size=2048,
        buffer_size=1_000_000,
        learning_starts=10 * n_envs,
        gradient_steps=2,
        learning_rate=1e-3,
        seed=seed,
        verbose=1,
    )
    started = time.perf_counter()
    model.learn(vector_steps * n_envs, log_interval=20)
    seconds = time.perf_counter() - started
    folder.mkdir(parents=True, exist_ok=True)
    save_actor_of(model, folder / "policy.pt", {"learner": "sac-batched", "n_envs": n_envs})
    evaluation = {"step": vector_steps * n_envs, **plain.evaluator(PolicyFile(folder / "policy.pt"))}
    learner = {"learner": "sac-batched", "n_envs": n_envs, "vector_steps": vector_steps, "seconds": seconds}
    # Evaluated once, at the end: the final policy is the best by validation too.
    return finish_sim_expert(
        spec, folder, seed, TwinConfig(), "SAC (batched)", [evaluation], learner, folder / "policy.pt"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--ensemble", nargs="*", default=[], help="further NARX models: the robust variant")
    parser.add_argument("--learner", choices=("apg", "sac"), required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--iterations", type=int, default=120, help="apg")
    parser.add_argument(
        "--budget",
        type=int,
        nargs=2,
        metavar=("MODEL_STEPS", "EVALUATIONS"),
        help="apg: ApgConfig.for_budget as the pipeline calls it (quick: 2500000 6, thesis: 30000000 100)",
    )
    parser.add_argument(
        "--apg", type=json.loads, default={}, help="apg: ApgConfig fields as JSON, e.g. '{\"batch\": 64}'"
    )
    parser.add_argument("--n-envs", type=int, default=256, help="sac")
    parser.add_argument("--vector-steps", type=int, default=600, help="sac")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    robust = {"randomise_delay_steps": 2, "randomise_gain": 0.1} if args.ensemble else {}
    spec = RunSpec(
        backend="model", model_path=args.model, ensemble_paths=tuple(args.ensemble), task="global", **robust
    )
    started = time.perf_counter()
    if args.learner == "apg":
        config = (
            ApgConfig.for_budget(*args.budget, **args.apg)
            if args.budget
            else ApgConfig(iterations=args.iterations, **args.apg)
        )
        result = train_apg_sim_expert(spec, config, args.out, args.seed, TwinConfig(), "APG sim expert")
    else:
        result = train_batched_sac(spec, args.out, args.n_envs, args.vector_steps, args.seed)
    summary = {"learner": args.learner, "wall_s": time.perf_counter() - started, **result["learner"]}
    for where in ("step", "skew", "plant", "plant_skew"):
        metrics = result["rollouts"][where]
        for key in ("steady_state_error_mm", "rms_error_mm", "oscillation_index_mm_s"):
            summary[f"{where}.{key}"] = metrics[key]
    summary["lag_bound.rms_error_mm"] = result["lag_bound"]["rms_error_mm"]
    emit(summary, args.json)


if __name__ == "__main__":
    main()
