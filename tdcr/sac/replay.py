"""Prior data in SAC's replay: a buffer that samples fixed prior transitions alongside online ones.

RLPD (Ball et al. 2023) keeps offline data in its own buffer and fills every batch half from
it and half from the agent's own transitions ("symmetric sampling"). SB3 has no such
sampler; :class:`MixedReplayBuffer` is a drop-in ``replay_buffer_class``: its online part is
SB3's ``ReplayBuffer`` unchanged, the prior part is loaded once from Parquet transition files
(the demonstrations schema of :mod:`tdcr.imitation.clone`, which sim-expert rollouts share).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from tdcr.errors import TdcrError
from tdcr.policies.demonstrations import Demonstrations, TransitionRecorder


def load_prior(paths: list[str] | tuple[str, ...], observation_size: int, action_size: int) -> Demonstrations:
    """Concatenate transition files; refuse files made for another observation or action size."""
    if not paths:
        raise TdcrError("no prior data files given")
    parts = []
    for path in paths:
        try:
            part = Demonstrations.from_parquet(Path(path))
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no such prior data file") from None
        if len(part.step) == 0:
            raise TdcrError(f"{path}: no transitions in this prior data file")
        if part.observation.shape[1] != observation_size or part.action.shape[1] != action_size:
            raise TdcrError(
                f"{path}: transitions have observations of size {part.observation.shape[1]} and "
                f"{part.action.shape[1]} actions; the environment has {observation_size} and {action_size}"
            )
        parts.append(part)
    return Demonstrations(
        *(np.concatenate([getattr(p, name) for p in parts]) for name in Demonstrations.__dataclass_fields__)
    )


def policy_transitions(policy, env, episodes: int, seed: int) -> Demonstrations:
    """Run ``policy`` (observation → action) for ``episodes`` whole episodes of ``env`` and
    keep every transition, e.g. the sim expert's rollouts on the model as prior data."""
    recorder = TransitionRecorder()
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode)
        step, done = 0, False
        while not done:
            action = np.clip(np.asarray(policy(observation), dtype=np.float32).reshape(-1), -1.0, 1.0)
            next_observation, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            recorder.add(episode, step, observation, action, reward, next_observation, info, truncated)
            observation, step = next_observation, step + 1
    return recorder.demonstrations()


class MixedReplayBuffer(ReplayBuffer):
    """SB3's replay buffer plus a fixed prior dataset; each batch takes ``round(prior_fraction ·
    batch_size)`` transitions from the prior (uniformly) and the rest from the online data
    (uniformly). Until the first online transition exists, batches come from the prior only.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        device: torch.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        prior_paths: tuple[str, ...] = (),
        prior_fraction: float = 0.5,
    ) -> None:
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        if not 0 <= prior_fraction <= 1:
            raise TdcrError(f"prior_fraction must lie in [0, 1]. Got {prior_fraction}")
        self.prior_fraction = prior_fraction
        prior = load_prior(prior_paths, observation_space.shape[0], action_space.shape[0])
        self.prior = ReplayBuffer(len(prior.step), observation_space, action_space, device)
        self._fill(self.prior, prior)

    @staticmethod
    def _fill(buffer: ReplayBuffer, data: Demonstrations) -> None:
        """Write all transitions into ``buffer`` at once (never terminated: the task has no end)."""
        size = len(data.step)
        buffer.observations[:size, 0] = data.observation
        buffer.next_observations[:size, 0] = data.next_observation
        buffer.actions[:size, 0] = data.action
        buffer.rewards[:size, 0] = data.reward
        buffer.dones[:size, 0] = 0.0
        buffer.full, buffer.pos = True, 0

    def online_size(self) -> int:
        return self.buffer_size if self.full else self.pos

    def prior_count(self, batch_size: int) -> int:
        """How many of a batch come from the prior data."""
        return batch_size if self.online_size() == 0 else round(self.prior_fraction * batch_size)

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        from_prior = self.prior_count(batch_size)
        parts = []
        if from_prior:
            parts.append(self.prior.sample(from_prior, env=env))
        if batch_size - from_prior:
            parts.append(super().sample(batch_size - from_prior, env=env))
        if len(parts) == 1:
            return parts[0]
        return ReplayBufferSamples(
            *(None if a is None else torch.cat([a, b]) for a, b in zip(*parts, strict=True))
        )
