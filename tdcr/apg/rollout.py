"""Differentiable closed-loop episodes on the NARX model for :mod:`tdcr.apg.learner`.

:class:`ModelRollout` runs a policy's mean actions on one or more NARX models
(:class:`tdcr.experts.trajectories.TorchNarx`) exactly as :class:`tdcr.envs.ReachEnv` would
(the same frames and reward, in PyTorch: :func:`torch_frames`, :func:`torch_rewards`, tested
equal to the NumPy definitions), for a batch of episodes drawn from a :class:`Bank` of settled
start commands and goals: blended (off-surface) goals, starts near the goal and goals that move
along a skew sine, with the ensemble member, action delay and tendon gain drawn per episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from stable_baselines3.sac.policies import Actor

from tdcr.apg.config import ApgConfig
from tdcr.control.frames import FrameLayout, check_ensemble, layout
from tdcr.envs.batched import tendon_limit_mm
from tdcr.envs.evaluation import skew_sine
from tdcr.experts.trajectories import TorchNarx, smooth_norm
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.coordinates import Workspace
from tdcr.policies.policy_file import mean_action
from tdcr.sysid.narx import NarxModel, settled_histories


def torch_frames(
    low: torch.Tensor,
    span: torch.Tensor,
    position_mm: torch.Tensor,
    action: torch.Tensor,
    goal_n: torch.Tensor,
) -> torch.Tensor:
    """:func:`tdcr.envs.reach.observation_frames` in PyTorch (differentiable; tested equal):
    positions (..., n_outputs) mm, actions (..., n_commands), normalised goals (..., goal_width)."""
    position = (position_mm - low) / span
    offset = goal_n - position[..., : goal_n.shape[-1]]
    distance = torch.sqrt((offset * offset).sum(-1, keepdim=True))
    direction = offset / distance.clamp_min(1e-12)
    frame = torch.cat([position, action, direction, distance], dim=-1)
    shape = layout(position.shape[-1], action.shape[-1], goal_n.shape[-1])
    return torch.clamp(
        frame, torch.tensor(shape.low, dtype=frame.dtype), torch.tensor(shape.high, dtype=frame.dtype)
    )


def torch_rewards(
    low: torch.Tensor,
    span: torch.Tensor,
    position_mm: torch.Tensor,
    goal_n: torch.Tensor,
    weights: torch.Tensor,
    smoothing: float = 1e-6,
) -> torch.Tensor:
    """:func:`tdcr.envs.reach.rewards` (unshaped) in PyTorch: −‖w ∘ (x − x_d)‖ normalised over
    the goal's coordinates, smoothed as −(√(‖·‖² + δ²) − δ) with δ = ``smoothing``: within δ
    of the reward, and quadratic near the goal, so the gradient shrinks as the tip settles
    instead of keeping its size (with the plain norm's constant-size gradient the policy
    chatters around the goal)."""
    difference = ((position_mm - low) / span)[..., : goal_n.shape[-1]] - goal_n
    return smoothing - torch.sqrt(((weights * difference) ** 2).sum(-1) + smoothing**2)


@dataclass
class Bank:
    """Start commands (n, n_commands) and the goals where the tip settles at them (n,
    goal_width) to draw episodes from (mm)."""

    commands_mm: np.ndarray
    positions_mm: np.ndarray


def goal_bank(
    model: NarxModel, commands_mm: np.ndarray, positions_mm: np.ndarray, config: ApgConfig, rng
) -> Bank:
    """The task's points (commands and the tip's goals) plus ``goal_bank`` random commands over
    their range, settled on ``model``."""
    extent = np.max(np.abs(commands_mm), axis=0)
    extra = rng.uniform(-extent, extent, (config.goal_bank, commands_mm.shape[1]))
    settle = round(config.settle_s * TRACKER_RATE_HZ)
    width = model.channels.goal_width
    settled = (
        settled_histories(model, extra, settle)[1][:, -1, :width] if len(extra) else np.zeros((0, width))
    )
    return Bank(np.vstack([commands_mm, extra]), np.vstack([positions_mm, settled]))


class ModelRollout:
    """Differentiable closed-loop episodes of a policy on one or more NARX models (of one set
    of widths, the first's: :attr:`layout`), rewarded as the env rewards them, with the
    optional ``joint_motion_penalty`` of the env's."""

    def __init__(
        self,
        members: list[NarxModel],
        workspace: Workspace,
        weights: np.ndarray,
        config: ApgConfig,
        joint_motion_penalty: float = 0.0,
    ) -> None:
        self.members, self.config = members, config
        check_ensemble([model.channels for model in members])
        self.layout = FrameLayout.of(members[0].channels)
        self.joint_motion_penalty = joint_motion_penalty
        self.narx = [TorchNarx(model) for model in members]
        self.limit = tendon_limit_mm(members[0])
        self.member_limits = [tendon_limit_mm(model) for model in members]
        self.low = torch.as_tensor(workspace.low_mm)
        self.span = torch.as_tensor(workspace.span_mm)
        self.weights = torch.as_tensor(np.asarray(weights, dtype=float))
        self.settle_steps = round(config.settle_s * TRACKER_RATE_HZ)

    def draw(self, bank: Bank, rng: np.random.Generator) -> dict:
        """One batch of episodes: start/goal indices, member (equal shares), delay and gain."""
        config = self.config
        n = config.batch
        randomised = len(self.members) > 1 or config.max_delay_steps > 0 or config.gain_spread > 0
        blended = rng.random(n) < config.blend_goals
        goal = rng.integers(len(bank.positions_mm), size=n)
        near = rng.random(n) < config.near_starts
        radius = config.near_radius_mm
        return {
            "start": rng.integers(len(bank.commands_mm), size=n),
            "goal": goal,
            "start_offset_mm": np.where(
                near[:, None], rng.uniform(-radius, radius, (n, bank.commands_mm.shape[1])), 0.0
            ),
            "near": near,
            "other_goal": rng.integers(len(bank.positions_mm), size=n),
            "blend": np.where(blended, rng.uniform(0.0, 0.5, n), 0.0),
            "move": np.where(
                rng.random(n) < config.moving_goals,
                rng.integers(config.horizon // 4, 3 * config.horizon // 4 + 1, n),
                0,
            ),
            "member": np.arange(n) % len(self.members),
            "delay": rng.integers(config.max_delay_steps + 1, size=n)
            if randomised
            else np.full(n, config.action_delay_steps),
            "gain": rng.uniform(1 - config.gain_spread, 1 + config.gain_spread, n)
            if randomised
            else np.ones(n),
        }

    def run(self, actor: Actor, bank: Bank, episodes: dict) -> torch.Tensor:
        """Rewards (B, H) of the policy's mean actions on the drawn episodes, differentiable."""
        config = self.config
        n, width = config.batch, self.layout.goal_width
        start = start_commands(bank, episodes)
        gain = torch.as_tensor(episodes["gain"])[:, None]
        goal_n = (torch.as_tensor(episode_goals(bank, episodes)) - self.low[:width]) / self.span[:width]
        groups = [np.flatnonzero(episodes["member"] == m) for m in range(len(self.members))]
        lines, position = [], torch.zeros(n, self.layout.n_outputs, dtype=torch.float64)
        for m, (model, narx) in enumerate(zip(self.members, self.narx, strict=True)):
            commands, positions = settled_histories(
                model, start[groups[m]] * episodes["gain"][groups[m], None], self.settle_steps
            )
            lines.append(narx.initial_lines(list(zip(commands, positions, strict=True))))
            position[groups[m]] = torch.as_tensor(positions[:, -1])
        action = torch.as_tensor(start / self.limit)
        pending = (
            (action * self.limit * gain)
            .unsqueeze(0)
            .repeat(max(config.max_delay_steps, config.action_delay_steps) + 1, 1, 1)
        )
        delay = torch.as_tensor(episodes["delay"])
        rows = torch.arange(n)
        limits = torch.as_tensor(self.member_limits)[torch.as_tensor(episodes["member"])][:, None]
        start_n = ((position - self.low) / self.span)[:, :width]
        profile = torch.as_tensor(goal_profile(episodes.get("move", np.zeros(n)), config.horizon))
        path = start_n[:, None] + profile[..., None] * (goal_n - start_n)[:, None]  # (B, H + 1, width)
        frame = torch_frames(self.low, self.span, position, action, path[:, 0])
        frames = frame[:, None, :].repeat(1, config.history, 1)
        rewards, previous_position, previous_action = [], position, action
        for k in range(1, config.horizon + 1):
            goal_n = path[:, k]
            action = mean_action(actor, frames.reshape(n, -1)).double()
            pending = torch.cat([(action * self.limit * gain)[None], pending[:-1]])
            sent = torch.clamp(pending[delay, rows], -limits, limits)
            position = torch.empty(n, self.layout.n_outputs, dtype=torch.float64)
            for m, narx in enumerate(self.narx):
                lines[m], position_m = narx.step(lines[m], sent[groups[m]])
                position = position.index_put((torch.as_tensor(groups[m]),), position_m)
            reward = torch_rewards(self.low, self.span, position, goal_n, self.weights, config.smoothing)
            if config.motion_penalty or config.action_penalty:
                motion = smooth_norm(((position - previous_position) / self.span)[:, :width])
                reward = reward - config.motion_penalty * motion
                reward = reward - config.action_penalty * smooth_norm(action - previous_action)
            if self.joint_motion_penalty:
                joint = smooth_norm(((position - previous_position) / self.span)[:, width:])
                reward = reward - self.joint_motion_penalty * joint
            rewards.append(reward)
            previous_position, previous_action = position, action
            frame = torch_frames(self.low, self.span, position, action, goal_n)
            frames = torch.cat([frame[:, None, :], frames[:, :-1]], dim=1)
        return torch.stack(rewards, dim=1)


def start_commands(bank: Bank, episodes: dict) -> np.ndarray:
    """The episodes' start commands (mm): the drawn bank command, or for a near start the
    goal's own command plus its offset."""
    start = bank.commands_mm[episodes["start"]]
    if "near" not in episodes:
        return start
    near = bank.commands_mm[episodes["goal"]] + episodes["start_offset_mm"]
    return np.where(episodes["near"][:, None], near, start)


def goal_profile(move_steps: np.ndarray, horizon: int) -> np.ndarray:
    """(B, horizon + 1) fraction of the way from start to goal that each episode's goal has
    moved after k steps: the skew sine over ``move_steps`` steps, then 1; 1 throughout where
    ``move_steps`` is 0 (a fixed goal)."""
    move = np.asarray(move_steps, dtype=float)[:, None]
    k = np.arange(horizon + 1)[None, :]
    moving = skew_sine(np.clip(k / np.maximum(move, 1), 0.0, 1.0))
    return np.where(move > 0, moving, 1.0)


def episode_goals(bank: Bank, episodes: dict) -> np.ndarray:
    """The episodes' goals (mm): ``(1 − t)·p_goal + t·p_other`` with t = ``episodes["blend"]``
    (0: the bank position itself); without blend entries, the bank positions."""
    goal = bank.positions_mm[episodes["goal"]]
    if "blend" not in episodes:
        return goal
    t = episodes["blend"][:, None]
    return (1 - t) * goal + t * bank.positions_mm[episodes["other_goal"]]
