"""A prior policy as the agent's base or guide, as Gymnasium wrappers around the reach env.

* :class:`ResidualAction` (residual RL, Johannink et al. 2019; Silver et al. 2018): the
  executed action is ``clip(guide(obs) + scale · a)``; the agent learns only a correction.
  The deployed controller is :func:`residual_policy` of guide and agent.
* :class:`JumpStart` (jump-start RL, Uchendu et al. 2023): for the first ``h`` steps of each
  episode the guide acts instead of the agent, and ``h`` shrinks linearly to 0 over
  training, so the agent first learns the end of episodes near the goal and then more and
  more of the approach. Its ``info["guide_action"]`` tells the learner which action was
  really executed (:class:`tdcr.sac.learner.TdcrSAC` stores that one in its replay buffer).

Both keep the env's observation and action spaces, so they pass Gymnasium's and SB3's
environment checkers.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tdcr.envs.evaluation import Policy
from tdcr.errors import TdcrError


class ResidualAction(gym.Wrapper):
    """Execute ``clip(guide(obs) + scale · action, -1, 1)``."""

    def __init__(self, env: gym.Env, guide: Policy, scale: float) -> None:
        super().__init__(env)
        if not 0 < scale <= 1:
            raise TdcrError(f"residual scale must lie in (0, 1]. Got {scale}")
        self.guide, self.scale = guide, scale
        self._observation: np.ndarray | None = None

    def reset(self, **kwargs):
        self._observation, info = self.env.reset(**kwargs)
        return self._observation, info

    def step(self, action):
        if self._observation is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        executed = residual_action(self.guide, self.scale, self._observation, action)
        self._observation, reward, terminated, truncated, info = self.env.step(executed)
        return self._observation, reward, terminated, truncated, info


def residual_action(guide: Policy, scale: float, observation: np.ndarray, action) -> np.ndarray:
    """Guide's action plus the scaled residual, clipped to the action range."""
    base = np.asarray(guide(observation), dtype=np.float64).reshape(-1)
    residual = np.asarray(action, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(residual)):
        raise TdcrError(f"residual action must be finite. Got {residual.tolist()}")
    return np.clip(base + scale * residual, -1.0, 1.0).astype(np.float32)


def residual_policy(guide: Policy, scale: float, agent: Policy) -> Policy:
    """The controller a residual agent deploys: guide plus the agent's scaled correction."""
    return lambda observation: residual_action(guide, scale, observation, agent(observation))


class JumpStart(gym.Wrapper):
    """The guide acts for the first ``handover()`` steps of each episode, fixed at its reset
    from ``t``, all steps so far: ``steps · max(0, 1 − t / until)``, rounded."""

    def __init__(self, env: gym.Env, guide: Policy, steps: int, until: int) -> None:
        super().__init__(env)
        if steps < 0 or until < 1:
            raise TdcrError(f"jump start needs steps >= 0 and until >= 1. Got {steps}, {until}")
        self.guide, self.steps, self.until = guide, steps, until
        self.total_steps = 0
        """Steps taken so far (set it when resuming a run)."""
        self._episode_step = 0
        self._guided_steps = 0
        self._observation: np.ndarray | None = None

    def handover(self) -> int:
        """Steps the guide would act in an episode starting now."""
        return round(self.steps * max(0.0, 1.0 - self.total_steps / self.until))

    def reset(self, **kwargs):
        self._episode_step = 0
        self._guided_steps = self.handover()
        self._observation, info = self.env.reset(**kwargs)
        return self._observation, info

    def step(self, action):
        if self._observation is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        guided = self._episode_step < self._guided_steps
        if guided:
            action = np.clip(np.asarray(self.guide(self._observation), dtype=np.float32), -1.0, 1.0)
        self._observation, reward, terminated, truncated, info = self.env.step(action)
        if guided:
            info = {**info, "guide_action": action}
        self._episode_step += 1
        self.total_steps += 1
        return self._observation, reward, terminated, truncated, info
