"""Behaviour cloning (thesis §3.4.2, eq. 2.33) of demonstrations in the schema of
:mod:`tdcr.policies.demonstrations` (e.g. the experts replayed by :mod:`tdcr.imitation.expert_replay`).

The student is the SAC actor of the agent it will warm-start (same layers, same tanh
squashing), trained by supervised learning on its mean action (MSE to the expert's action),
with trajectories held out for validation and early stopping; it is saved as a policy file
that ``tdcr train --init`` accepts. :func:`plot_clone_curve` draws its learning curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tdcr.plotting import new_figure, save_figure
from tdcr.policies.demonstrations import Demonstrations
from tdcr.policies.policy_file import mean_action, save_actor_of
from tdcr.sac.config import SacConfig
from tdcr.sac.learner import TdcrSAC


@dataclass(frozen=True)
class CloneConfig:
    """Supervised training of the student (the SAC actor) on the demonstrations."""

    validation_fraction: float = 0.15
    """Share of trajectories held out (whole trajectories, chosen at random)."""
    batch_size: int = 256
    learning_rate: float = 1e-3
    max_epochs: int = 300
    patience: int = 20
    """Epochs without validation improvement before stopping (best weights kept)."""
    seed: int = 0


@dataclass
class CloneResult:
    model: TdcrSAC
    train_mse: list[float]
    validation_mse: list[float]
    best_epoch: int

    def summary(self) -> dict:
        return {
            "epochs": len(self.train_mse),
            "best_epoch": self.best_epoch,
            "train_mse": self.train_mse[self.best_epoch],
            "validation_mse": self.validation_mse[self.best_epoch],
        }


def clone(demos: Demonstrations, env, sac_config: SacConfig, config: CloneConfig) -> CloneResult:
    """Fit a fresh SAC actor's mean action to the expert actions (MSE, early stopping)."""
    torch.manual_seed(config.seed)
    model = TdcrSAC("MlpPolicy", env, **sac_config.sb3_kwargs())
    actor = model.actor
    rng = np.random.default_rng(config.seed)
    episodes = np.unique(demos.episode)
    held_out = rng.choice(
        episodes, size=max(1, round(config.validation_fraction * len(episodes))), replace=False
    )
    is_val = np.isin(demos.episode, held_out)
    tensors = {
        name: torch.as_tensor(getattr(demos, name), dtype=torch.float32) for name in ("observation", "action")
    }
    train_idx, val_idx = np.nonzero(~is_val)[0], np.nonzero(is_val)[0]
    optimiser = torch.optim.Adam(
        list(actor.latent_pi.parameters()) + list(actor.mu.parameters()), lr=config.learning_rate
    )

    def student(observations: torch.Tensor) -> torch.Tensor:
        return mean_action(actor, actor.extract_features(observations, actor.features_extractor))

    def mse(indices: np.ndarray) -> float:
        with torch.no_grad():
            predicted = student(tensors["observation"][indices])
            return float(((predicted - tensors["action"][indices]) ** 2).mean())

    train_curve, val_curve, best, best_state, since = [], [], float("inf"), None, 0
    for _epoch in range(config.max_epochs):
        for batch in np.array_split(rng.permutation(train_idx), max(1, len(train_idx) // config.batch_size)):
            loss = ((student(tensors["observation"][batch]) - tensors["action"][batch]) ** 2).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        train_curve.append(mse(train_idx))
        val_curve.append(mse(val_idx))
        if val_curve[-1] < best:
            best, since = val_curve[-1], 0
            best_state = {k: v.clone() for k, v in actor.state_dict().items()}
        else:
            since += 1
            if since >= config.patience:
                break
    actor.load_state_dict(best_state)
    return CloneResult(model, train_curve, val_curve, int(np.argmin(val_curve)))


def save_student(result: CloneResult, path: Path, metadata: dict) -> Path:
    return save_actor_of(result.model, path, {"made_by": "behaviour cloning", **result.summary(), **metadata})


def plot_clone_curve(result: CloneResult, path: Path) -> Path:
    """Train and held-out MSE per epoch, with the kept epoch."""
    figure, ax = new_figure()
    ax.semilogy(result.train_mse, label="train")
    ax.semilogy(result.validation_mse, label="held-out trajectories")
    ax.axvline(result.best_epoch, color="k", ls=":", lw=0.8, label=f"kept: epoch {result.best_epoch}")
    ax.set(xlabel="epoch", ylabel="MSE of the mean action", title="Behaviour cloning (eq. 2.33)")
    ax.legend()
    ax.grid(alpha=0.3)
    return save_figure(figure, path)
