"""SB3's SAC update with less work per gradient step, on SB3's own networks and optimisers.

:func:`fused_train` does what ``stable_baselines3.SAC.train`` does, step for step and in the
same order (entropy coefficient, critics, actor, target critics; the same replay samples and
the same random draws, so a run is SB3's to float rounding), and skips what SB3 computes and
throws away:

* the squashed Gaussian's action and log-probability straight from the actor's mean and
  log-std (SB3 builds a ``torch.distributions.Normal`` with argument validation twice per
  step);
* no critic weight gradients in the actor's backward pass (SB3 computes them and the next
  ``zero_grad`` drops them): the critics' parameters are frozen for it;
* the Polyak update of the target critics in one ``torch._foreach_lerp_`` (SB3: two ops per
  tensor);
* the losses stay tensors until the end of the call (SB3: one ``.item()`` per loss per step).

On top of SB3's loss the actor's loss can take extra terms (``actor_terms``: a callable of
the actor and the batch), e.g. for non-smooth actions (:class:`ActionSmoothness`, CAPS) or the
pull towards a prior policy once per update: off by default, and with none a run is still SB3's.

The model stays an SB3 SAC, so the warm starts (prior data, prior regularisation, the guide
wrappers, regularised critics), checkpoints and resume work unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from stable_baselines3 import SAC

from tdcr.policies.policy_file import mean_action

LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
SQUASH_EPSILON = 1e-6
"""SB3's ``SquashedDiagGaussianDistribution`` epsilon in log(1 − tanh² + ε)."""


def squashed_sample(actor, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised action tanh(μ + σ·ε) of SB3's SAC ``actor`` and its log-probability
    (shape (n, 1)), as ``actor.action_log_prob`` computes them (ε drawn from PyTorch's
    generator the same way)."""
    mean, log_std, _ = actor.get_action_dist_params(observations)
    return squashed_gaussian(mean, log_std, torch.empty_like(mean).normal_())


def squashed_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The action tanh(μ + σ·ε) for the standard normal draws ``noise`` ε and its
    log-probability under the squashed Gaussian (shape (n, 1))."""
    std = log_std.exp()
    gaussian = mean + noise * std
    action = torch.tanh(gaussian)
    log_prob = -((gaussian - mean) ** 2) / (2 * std**2) - log_std - LOG_SQRT_2PI
    squash = torch.log(1 - action**2 + SQUASH_EPSILON)
    return action, (log_prob - squash).sum(dim=1, keepdim=True)


@dataclass(frozen=True)
class ActionSmoothness:
    """CAPS (Mysore et al. 2021, "Regularizing action policies for smooth control"): terms
    added to the actor's loss so that its deterministic action μ(s) = tanh(mean) neither
    jumps between consecutive steps nor with small changes of the observation. SAC on the
    plant otherwise learns a policy whose action jumps by about half its range every step
    at the goal and rings there (``benchmarks/RESULTS.md``)."""

    temporal: float = 0.0
    """λ_T of λ_T·E‖μ(s) − μ(s')‖ over the batch's transitions (s, s')."""
    spatial: float = 0.0
    """λ_S of λ_S·E‖μ(s) − μ(s̃)‖, s̃ = s + σ·ε, ε ~ N(0, I)."""
    noise: float = 0.02
    """σ of the spatial term, in observation units."""

    @property
    def active(self) -> bool:
        return self.temporal > 0 or self.spatial > 0

    def __call__(self, actor, batch) -> torch.Tensor:
        """The added loss for a replay batch (an ``actor_terms`` callable)."""
        return self.penalty(actor, batch.observations, batch.next_observations)

    def penalty(self, actor, observations: torch.Tensor, next_observations: torch.Tensor) -> torch.Tensor:
        """The added loss (a scalar) for a batch, differentiable in the actor's weights."""

        def mean(states: torch.Tensor) -> torch.Tensor:
            return mean_action(actor, actor.extract_features(states, actor.features_extractor))

        now = mean(observations)
        loss = torch.zeros(())
        if self.temporal > 0:
            loss = loss + self.temporal * (now - mean(next_observations)).norm(dim=1).mean()
        if self.spatial > 0:
            nearby = observations + self.noise * torch.randn_like(observations)
            loss = loss + self.spatial * (now - mean(nearby)).norm(dim=1).mean()
        return loss


NO_SMOOTHNESS = ActionSmoothness()

ActorTerms = Callable[[Any, Any], torch.Tensor]
"""Extra loss terms of the actor: (actor, replay batch) → scalar tensor."""


def minimum_q(critic, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The smallest of the critics' Q-values, shape (n, 1)."""
    values = critic(observations, actions)
    smallest = values[0]
    for value in values[1:]:
        smallest = torch.minimum(smallest, value)
    return smallest


def td_target(
    actor,
    critic_target,
    next_observations: torch.Tensor,
    rewards: torch.Tensor,
    dones: torch.Tensor,
    discounts: torch.Tensor | float,
    ent_coef: torch.Tensor,
) -> torch.Tensor:
    """The critics' soft TD target r + (1 − d)·γ·(min Q′(s′, a′) − α·log π(a′|s′)), a′ ~ π(s′),
    without gradients."""
    with torch.no_grad():
        next_actions, next_log_prob = squashed_sample(actor, next_observations)
        next_q = minimum_q(critic_target, next_observations, next_actions)
        return rewards + (1 - dones) * discounts * (next_q - ent_coef * next_log_prob)


def critic_loss(
    critic, observations: torch.Tensor, actions: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """SB3's critic loss: half the sum over the critics of their mean squared TD errors."""
    return 0.5 * sum(F.mse_loss(q, target) for q in critic(observations, actions))


def actor_loss(
    critic, observations: torch.Tensor, actions: torch.Tensor, log_prob: torch.Tensor, ent_coef: torch.Tensor
) -> torch.Tensor:
    """SAC's actor loss E[α·log π(a|s) − min Q(s, a)] for the policy's actions ``actions``."""
    return (ent_coef * log_prob - minimum_q(critic, observations, actions)).mean()


@dataclass(frozen=True)
class StepFunctions:
    """The network computations of one SAC step, which :func:`sac_step` runs with the
    optimisers' steps between them: eager (:data:`EAGER`) or, e.g., through ``torch.compile``
    (``benchmarks/learner_speed.py`` measures that: no faster on this CPU)."""

    sample: Callable = squashed_sample
    target: Callable = td_target
    critic_loss: Callable = critic_loss
    actor_loss: Callable = actor_loss


EAGER = StepFunctions()


def sac_step(
    model: SAC,
    batch,
    targets: list[torch.Tensor],
    sources: list[torch.Tensor],
    actor_terms: ActorTerms | None = None,
    functions: StepFunctions = EAGER,
) -> tuple[torch.Tensor, ...]:
    """One SAC gradient step on ``batch`` (SB3 ``ReplayBufferSamples``): entropy coefficient,
    critics, actor (plus ``actor_terms`` if given) and (each step, SB3's default
    interval) the target critics, whose parameters ``targets`` move towards the critics'
    ``sources`` (same order); the networks' computations by ``functions``. Returns the
    detached entropy coefficient, its loss (0 when fixed), the critic loss and the actor loss."""
    actor, critic = model.actor, model.critic
    actions_pi, log_prob = functions.sample(actor, batch.observations)
    if model.log_ent_coef is not None:
        ent_coef = torch.exp(model.log_ent_coef.detach())
        ent_coef_loss = -(model.log_ent_coef * (log_prob + model.target_entropy).detach()).mean()
        model.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        model.ent_coef_optimizer.step()
    else:
        ent_coef, ent_coef_loss = model.ent_coef_tensor, torch.zeros(())
    discounts = batch.discounts if batch.discounts is not None else model.gamma
    target = functions.target(
        actor, model.critic_target, batch.next_observations, batch.rewards, batch.dones, discounts, ent_coef
    )
    q_loss = functions.critic_loss(critic, batch.observations, batch.actions, target)
    critic.optimizer.zero_grad()
    q_loss.backward()
    critic.optimizer.step()
    critic.requires_grad_(False)
    try:
        pi_loss = functions.actor_loss(critic, batch.observations, actions_pi, log_prob, ent_coef)
        if actor_terms is not None:
            pi_loss = pi_loss + actor_terms(actor, batch)
        actor.optimizer.zero_grad()
        pi_loss.backward()
    finally:
        critic.requires_grad_(True)
    actor.optimizer.step()
    with torch.no_grad():
        torch._foreach_lerp_(targets, sources, model.tau)
    return ent_coef, ent_coef_loss.detach(), q_loss.detach(), pi_loss.detach()


def fused_train(
    model: SAC,
    gradient_steps: int,
    batch_size: int,
    actor_terms: ActorTerms | None = None,
    functions: StepFunctions = EAGER,
) -> None:
    """``model.train(gradient_steps, batch_size)`` of SB3's SAC done by :func:`sac_step` (with
    ``actor_terms`` in the actor's loss, the networks' computations by ``functions``), with
    the same logger records."""
    if model.target_update_interval != 1 or model.use_sde or model.batch_norm_stats:
        raise ValueError(
            "the fused learner does SAC with a target update every step, no gSDE and no batch norm; "
            "use learner 'sb3' for other settings"
        )
    model.policy.set_training_mode(True)
    optimizers = [model.actor.optimizer, model.critic.optimizer]
    if model.ent_coef_optimizer is not None:
        optimizers.append(model.ent_coef_optimizer)
    model._update_learning_rate(optimizers)
    targets, sources = list(model.critic_target.parameters()), list(model.critic.parameters())
    steps = [
        sac_step(
            model,
            model.replay_buffer.sample(batch_size, env=model._vec_normalize_env),
            targets,
            sources,
            actor_terms,
            functions,
        )
        for _ in range(gradient_steps)
    ]
    ent_coefs, ent_coef_losses, critic_losses, actor_losses = (
        torch.stack(v).mean() for v in zip(*steps, strict=True)
    )
    model._n_updates += gradient_steps
    model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
    model.logger.record("train/ent_coef", float(ent_coefs))
    model.logger.record("train/actor_loss", float(actor_losses))
    model.logger.record("train/critic_loss", float(critic_losses))
    if model.log_ent_coef is not None:
        model.logger.record("train/ent_coef_loss", float(ent_coef_losses))
