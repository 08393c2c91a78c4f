"""Model-based policy learning: analytic policy gradients through the NARX model.

The policy (the SAC actor's network: ``net_arch`` ReLU layers, a linear mean head, tanh) is
run closed loop on the differentiable free run of the identified model
(:class:`tdcr.experts.trajectories.TorchNarx`) for a batch of episodes from settled starts to
goals, exactly as :class:`tdcr.envs.ReachEnv` would run it (the same frames, frame stack,
reward and tendon scaling; checked against the NumPy definitions in the tests), and the mean
reward over the batch and the horizon is maximised by backpropagation through time with Adam.
No critic, no replay, no exploration noise: the model is the critic.

Starts and goals are drawn per episode from a bank of the model's settled positions for
random commands within the task's command grid (the grid points included), so the policy sees
goals between the training points, where the evaluation protocol puts its goals. Part of each
batch (``ApgConfig``: measured in ``benchmarks/RESULTS.md``) has goals blended between two
bank positions (off the reachable surface, as the evaluation's goals are), starts near the
goal (the last millimetres of settling) or goals that move along the skew sine of the
practical reference (moving goals, as on that reference). The robust
variant draws per episode the ensemble member, an action delay and a tendon gain (what
:class:`tdcr.envs.RandomisedNarxBackend` draws). The best policy by validation (lowest
steady-state error on the evaluator's reference, as the thesis kept its best evaluation) is
written as a policy file (:mod:`tdcr.policies.policy_file`): it loads wherever a SAC policy
file loads.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tdcr.apg.config import ApgConfig, make_actor
from tdcr.apg.rollout import ModelRollout, goal_bank
from tdcr.io import write_json_atomic
from tdcr.policies.policy_file import mean_action, save_policy
from tdcr.sac.learner import BEST_POLICY
from tdcr.sysid.narx import NarxModel, model_workspace

Evaluator = Any
"""Callable policy → dict of metrics (mm, lower is better), e.g. a reference evaluator."""


def horizon_weights(horizon: int, settle_start: int, settle_weight: float) -> np.ndarray:
    """Per-step weights of the training loss, mean 1: 1 before ``settle_start``,
    ``settle_weight`` from it on, all divided by their mean (so the loss keeps the reward's
    scale and the learning rate its meaning)."""
    weights = np.where(np.arange(horizon) < settle_start, 1.0, settle_weight)
    return weights / weights.mean()


@dataclass
class ApgResult:
    """What a training run produced."""

    policy_path: Path
    """The best policy by validation (``best_policy.pt``; the final one is ``policy.pt``)."""
    evaluations: list[dict]
    best: dict
    seconds: float
    final_loss: float


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """PyTorch's CPU thread count set to ``n`` inside the block, restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def validation_points(config: ApgConfig) -> list[int]:
    """Iterations after which the policy is validated (0 = before the first step, ..., the last)."""
    return sorted(
        {round(k * config.iterations / (config.evaluations - 1)) for k in range(config.evaluations)}
    )


def train_apg(
    members: list[NarxModel],
    commands_mm: np.ndarray,
    positions_mm: np.ndarray,
    weights: np.ndarray,
    config: ApgConfig,
    folder: Path,
    evaluator: Evaluator,
    metadata: dict | None = None,
    progress: bool = True,
    joint_motion_penalty: float = 0.0,
) -> ApgResult:
    """Train a policy by analytic policy gradients on ``members`` (the first: nominal, whose
    workspace normalises observations and whose channels are the policy's widths) from starts
    at ``commands_mm`` to goals at the tip of ``positions_mm`` (the global task's settled
    points; plus the random bank); validate with ``evaluator``; write the final policy to
    ``folder/policy.pt`` and the best by validation to ``folder/best_policy.pt`` (as SAC runs
    do), with the config in ``folder/run.json``. ``weights`` (one per goal coordinate) and
    ``joint_motion_penalty`` are the env's reward's."""
    folder = Path(folder)
    with torch_threads(config.threads):
        folder.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(config.seed)
        rng = np.random.default_rng(config.seed)
        write_json_atomic(
            folder / "run.json", {"learner": "apg", "config": config.to_dict(), **(metadata or {})}
        )
        workspace = model_workspace(members[0])
        bank = goal_bank(
            members[0], np.asarray(commands_mm, float), np.asarray(positions_mm, float), config, rng
        )
        rollout = ModelRollout(members, workspace, weights, config, joint_motion_penalty)
        actor = make_actor(config, rollout.layout)
        optimiser = torch.optim.Adam(actor.parameters(), lr=config.learning_rate)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(
            optimiser, config.iterations, config.learning_rate * config.final_lr_fraction
        )
        step_weights = torch.as_tensor(
            horizon_weights(config.horizon, config.settle_start, config.settle_weight)
        )
        points = set(validation_points(config))
        evaluations: list[dict] = []
        best: dict = {config.select_by: float("inf")}
        best_state = None
        started = time.perf_counter()
        loss = torch.tensor(0.0)

        def validate(iteration: int) -> None:
            nonlocal best, best_state

            def policy(observation: np.ndarray) -> np.ndarray:
                return mean_action(actor, torch.as_tensor(observation)[None])[0].numpy()

            with torch.no_grad():
                result = {
                    "step": iteration * config.batch * config.horizon,
                    "iteration": iteration,
                    **evaluator(policy),
                }
            result["seconds"] = time.perf_counter() - started
            evaluations.append(result)
            if result[config.select_by] < best[config.select_by]:
                best = {"index": len(evaluations) - 1, **result}
                best_state = {k: v.clone() for k, v in actor.state_dict().items()}

        bar = tqdm(range(config.iterations), desc="apg", disable=not progress, unit="it")
        validate(0)
        for iteration in bar:
            rewards = rollout.run(actor, bank, rollout.draw(bank, rng))
            loss = -(rewards * step_weights).mean()
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(actor.parameters(), config.max_grad_norm)
            optimiser.step()
            schedule.step()
            if iteration + 1 in points:
                validate(iteration + 1)
            bar.set_postfix(loss=f"{loss.item():.4f}", best=f"{best[config.select_by]:.2f} mm")
        file_metadata = {"learner": "apg", "config": config.to_dict(), **(metadata or {})}
        shape = (int(actor.observation_space.shape[0]), rollout.layout.n_commands, list(config.net_arch))
        channels = members[0].channels
        save_policy(folder / "policy.pt", actor, *shape, file_metadata, channels=channels)
        actor.load_state_dict(best_state)
        best_metadata = {**file_metadata, "best_evaluation": best}
        path = save_policy(folder / BEST_POLICY, actor, *shape, best_metadata, channels=channels)
        seconds = time.perf_counter() - started
        return ApgResult(path, evaluations, best, seconds, loss.item())
