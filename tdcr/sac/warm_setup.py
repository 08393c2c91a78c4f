"""Set a fresh SAC agent up as a :class:`~tdcr.sac.config.WarmStartConfig` says: the warm-
started actor, its exploration std, the prior policy it is pulled towards, critic
pretraining, the guide wrapper around the env, and what the trained agent deploys."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC

from tdcr.envs.evaluation import Policy
from tdcr.errors import TdcrError
from tdcr.policies.guides import JumpStart, ResidualAction, residual_policy
from tdcr.policies.policy_file import PolicyFile, warm_start
from tdcr.sac.config import WarmStartConfig
from tdcr.sac.critics import pretrain_critic


def deterministic(model: SAC) -> Policy:
    """The mean action of ``model``'s policy."""
    return lambda observation: model.predict(observation, deterministic=True)[0]


def set_action_std(actor, std: float) -> None:
    """Make the actor's exploration std (before tanh) ``std`` everywhere."""
    with torch.no_grad():
        actor.log_std.weight.zero_()
        actor.log_std.bias.fill_(float(np.log(std)))


def zero_mean_action(actor) -> None:
    """Make the actor's mean action 0 everywhere (a residual agent starts as its guide)."""
    with torch.no_grad():
        actor.mu.weight.zero_()
        actor.mu.bias.zero_()


def wrap_with_guide(env, warm: WarmStartConfig, guide: Policy | None):
    """``env`` with the guide as residual base or jump-starter (unchanged without a guide)."""
    if warm.guide == "none":
        if guide is not None:
            raise TdcrError("a guide policy was given but the warm start's guide mode is 'none'")
        return env
    if guide is None:
        raise TdcrError(f"guide mode {warm.guide!r} needs a guide policy file")
    if warm.guide == "residual":
        return ResidualAction(env, guide, warm.residual_scale)
    return JumpStart(env, guide, warm.jump_start_steps, warm.jump_start_until)


def deployed_policy(model: SAC, warm: WarmStartConfig, guide: Policy | None) -> Policy:
    """What the trained agent would run on the plant."""
    agent = deterministic(model)
    if warm.guide == "residual":
        return residual_policy(guide, warm.residual_scale, agent)
    return agent


class NoCorrection:
    """The prior of a residual agent that starts from its guide: a mean correction of 0."""

    def __init__(self, action_size: int) -> None:
        self.action_size = action_size

    def mean_actions(self, observations: torch.Tensor) -> torch.Tensor:
        return torch.zeros(len(observations), self.action_size)


def attach_prior_policy(model, warm: WarmStartConfig, init_policy: Path | None) -> None:
    """Give ``model`` the prior μ₀ its regularisation pulls towards: the warm-start policy
    file, or for a residual agent without one no correction (the guide alone). It is not
    saved with the model, so a resume attaches it again."""
    if not warm.prior_regularisation:
        return
    if init_policy is not None:
        model.prior_policy = PolicyFile(init_policy)
    elif warm.guide == "residual":
        model.prior_policy = NoCorrection(int(model.action_space.shape[0]))
    else:
        raise TdcrError(
            "prior_regularisation needs a warm-start policy (init) or a residual guide to stay close to"
        )


def initialise(model, warm: WarmStartConfig, init_policy: Path | None) -> dict[str, Any]:
    """Warm-start a fresh agent as ``warm`` says; returns what was done (for ``run.json``)."""
    done: dict[str, Any] = {"init_metadata": warm_start(model, init_policy) if init_policy else None}
    attach_prior_policy(model, warm, init_policy)
    if warm.guide == "residual":
        zero_mean_action(model.actor)
    if warm.initial_action_std is not None:
        set_action_std(model.actor, warm.initial_action_std)
    if warm.critic_pretrain_steps:
        started = time.perf_counter()
        losses = pretrain_critic(
            model, model.replay_buffer.prior, warm.critic_pretrain_steps, model.batch_size
        )
        done["critic_pretraining"] = {
            "steps": warm.critic_pretrain_steps,
            "first_loss": losses[0],
            "last_loss": losses[-1],
            "seconds": time.perf_counter() - started,
        }
    return done


def policy_metadata(
    model: SAC, warm: WarmStartConfig, guide_policy: Path | None, run_metadata: dict[str, Any] | None
) -> dict[str, Any]:
    """What a policy file of this run records: the steps trained so far, the run's metadata
    and, for a residual agent, its guide and scale (so that the file deploys guide plus
    correction, :class:`tdcr.policies.policy_file.PolicyFile`)."""
    metadata = {"trained_steps": int(model.num_timesteps), **(run_metadata or {})}
    if warm.guide == "residual":
        metadata["residual_of"] = {"guide": str(guide_policy), "scale": warm.residual_scale}
    return metadata
