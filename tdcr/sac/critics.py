"""Critics that carry prior knowledge: regularised networks and critic-only TD training.

* :class:`RegularisedCriticPolicy`: SB3's SAC policy whose critics put dropout and/or
  LayerNorm after every hidden layer (Linear → Dropout → LayerNorm → ReLU, as in DroQ,
  Hiraoka et al. 2022; RLPD uses the LayerNorm). The actor is unchanged, so policy files
  and warm starts fit it.
* :func:`critic_update`: one TD step of the critics alone, with the target computed exactly
  as SB3's SAC does (min of the target critics at the current actor's next action, minus the
  entropy term), followed by the Polyak update (every step: SAC's default
  ``target_update_interval`` of 1). Used to pretrain the critics on prior data (the soft value
  of the initial actor on the prior's states) and for the critic-only warm-up on the plant.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac.policies import SACPolicy
from torch import nn


def regularised_mlp(input_size: int, net_arch: list[int], dropout: float, layer_norm: bool) -> nn.Sequential:
    """An MLP with one output whose hidden layers are Linear → [Dropout] → [LayerNorm] → ReLU."""
    layers: list[nn.Module] = []
    size = input_size
    for width in net_arch:
        layers.append(nn.Linear(size, width))
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        if layer_norm:
            layers.append(nn.LayerNorm(width))
        layers.append(nn.ReLU())
        size = width
    layers.append(nn.Linear(size, 1))
    return nn.Sequential(*layers)


class RegularisedCritic(ContinuousCritic):
    """SB3's twin Q-networks with dropout/LayerNorm in the hidden layers."""

    def __init__(self, *args, dropout: float = 0.0, layer_norm: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        input_size = kwargs["features_dim"] + int(self.action_space.shape[0])
        self.q_networks = []
        for index in range(self.n_critics):
            network = regularised_mlp(input_size, kwargs["net_arch"], dropout, layer_norm)
            self.add_module(f"qf{index}", network)  # replaces SB3's plain MLP of the same name
            self.q_networks.append(network)


class RegularisedCriticPolicy(SACPolicy):
    """SAC policy with :class:`RegularisedCritic` critics (``critic_dropout``, ``critic_layer_norm``)."""

    def __init__(self, *args, critic_dropout: float = 0.0, critic_layer_norm: bool = False, **kwargs) -> None:
        self.critic_dropout, self.critic_layer_norm = critic_dropout, critic_layer_norm
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor=None) -> RegularisedCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return RegularisedCritic(
            **critic_kwargs, dropout=self.critic_dropout, layer_norm=self.critic_layer_norm
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict:
        return {
            **super()._get_constructor_parameters(),
            "critic_dropout": self.critic_dropout,
            "critic_layer_norm": self.critic_layer_norm,
        }


def entropy_coefficient(model) -> torch.Tensor:
    """SAC's current entropy coefficient α (learned or fixed)."""
    if model.log_ent_coef is not None:
        return torch.exp(model.log_ent_coef.detach())
    return model.ent_coef_tensor


def critic_update(model, batch) -> float:
    """One TD step of ``model``'s critics on ``batch`` (an SB3 ``ReplayBufferSamples``); the
    actor and α are not changed. Returns the critic loss."""
    with torch.no_grad():
        next_actions, next_log_prob = model.actor.action_log_prob(batch.next_observations)
        next_q = torch.cat(model.critic_target(batch.next_observations, next_actions), dim=1)
        next_q = next_q.min(dim=1, keepdim=True).values - entropy_coefficient(model) * next_log_prob.reshape(
            -1, 1
        )
        discounts = batch.discounts if batch.discounts is not None else model.gamma
        target = batch.rewards + (1 - batch.dones) * discounts * next_q
    loss = 0.5 * sum(F.mse_loss(q, target) for q in model.critic(batch.observations, batch.actions))
    model.critic.optimizer.zero_grad()
    loss.backward()
    model.critic.optimizer.step()
    polyak_update(model.critic.parameters(), model.critic_target.parameters(), model.tau)
    return float(loss.detach())


def pretrain_critic(model, buffer, steps: int, batch_size: int) -> list[float]:
    """``steps`` critic-only TD steps on batches from ``buffer``; the loss per step."""
    model.policy.set_training_mode(True)
    losses = [critic_update(model, buffer.sample(batch_size)) for _ in range(steps)]
    model.policy.set_training_mode(False)
    return losses
