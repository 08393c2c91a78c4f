"""How much a policy's action jumps from step to step at the goal: the chatter behind ringing.

Runs a policy file deterministically for one episode of the local task on the default twin
(``--invalid valid_only`` as the from-scratch agent) and prints, over the last 60 steps (the
settled part of the 200-step episode), the mean |Δa| per action component (actions in
[-1, 1]; 1 = 8 mm of tendon), the actions' spread and the tip's error. A settled controller
holds its action: |Δa| ≈ 0; SAC from scratch at 100,000 steps jumps by about half its range
every step (``benchmarks/RESULTS.md``).

    python benchmarks/action_chatter.py runs/train/policy.pt [more.pt ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tdcr.envs.registration import make_reach
from tdcr.policies.policy_file import PolicyFile

SETTLED = 60
"""Last steps of the episode that count as settled."""


def rounded(values: np.ndarray) -> list[float]:
    return [round(float(v), 3) for v in values]


def chatter(policy_path: str, invalid_mode: str, seed: int) -> dict:
    """Action change and error statistics over the settled part of one local episode."""
    policy = PolicyFile(policy_path)
    env = make_reach("plant", "local", invalid_mode=invalid_mode)
    observation, _ = env.reset(seed=seed)
    actions, errors = [], []
    truncated = False
    while not truncated:
        action = policy(observation)
        observation, _, _, truncated, info = env.step(action)
        actions.append(action)
        errors.append(info["error_mm"])
    settled = np.asarray(actions[-SETTLED:])
    return {
        "policy": policy_path,
        "mean_action_change": rounded(np.abs(np.diff(settled, axis=0)).mean(axis=0)),
        "action_std": rounded(settled.std(axis=0)),
        "mean_error_mm": round(float(np.mean(errors[-SETTLED:])), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+")
    parser.add_argument("--invalid", default="valid_only", choices=["valid_only", "extrapolate"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for path in args.policies:
        print(json.dumps(chatter(path, args.invalid, args.seed)))


if __name__ == "__main__":
    main()
