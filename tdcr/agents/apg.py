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
written as a policy file (:mod:`tdcr.agents.policy_file`): it loads wherever a SAC policy
file loads.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.sac.policies import Actor
from tqdm import tqdm

from tdcr.agents.policy_file import mean_action, save_policy
from tdcr.agents.sac import BEST_POLICY
from tdcr.envs.batched import tendon_limit_mm
from tdcr.envs.evaluation import skew_sine
from tdcr.envs.reach import FRAME_HIGH, FRAME_LOW
from tdcr.errors import TdcrError
from tdcr.experts.trajectories import TorchNarx, smooth_norm
from tdcr.io import write_json_atomic
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.plant.coordinates import Workspace
from tdcr.sysid.narx import NarxModel, model_workspace, settled_histories

Evaluator = Any
"""Callable policy → dict of metrics (mm, lower is better), e.g. a reference evaluator."""


@dataclass(frozen=True)
class ApgConfig:
    """Knobs of analytic-policy-gradient training (defaults: chosen by the runs in
    ``benchmarks/RESULTS.md``)."""

    iterations: int = 100
    """Gradient steps (one per batch of episodes)."""
    batch: int = 256
    """Episodes (start/goal pairs) per gradient step."""
    horizon: int = 120
    """Steps per episode (3 s: time to settle after the move; the env's episode is 200)."""
    learning_rate: float = 3e-3
    """Adam step size, decayed by cosine to ``final_lr_fraction`` of it over the run."""
    max_grad_norm: float = 1.0
    """Gradient norm clip (backpropagation through 200 closed-loop steps can spike)."""
    goal_bank: int = 512
    """Random commands (uniform over the task's command range) whose settled positions join
    the grid points as starts and goals; 0: the grid points only (the env's global task)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers: the SAC actor's, so the policy file warm-starts SAC."""
    history: int = 10
    """Frames stacked (the env's 10)."""
    max_delay_steps: int = 0
    """Robust variant: action delay drawn per episode from 0..this."""
    gain_spread: float = 0.0
    """Robust variant: tendon gain drawn per episode from [1 − g, 1 + g]."""
    action_delay_steps: int = 0
    """Fixed action delay when not randomising (the model backend's 0)."""
    evaluations: int = 11
    """Validations (from iteration 0 to the last, evenly); the best is kept."""
    select_by: str = "steady_state_error_mm"
    """The validation metric whose lowest value picks the kept policy. Not the evaluator's
    ``score_mm`` (step-reference RMS): the jumps between goals dominate that one, it moved
    only 16.3–17.8 mm over a 300-iteration run while the steady-state error fell 10.7 → 4.1 mm."""
    settle_s: float = 3.0
    """How long a start command is held before an episode (the env's)."""
    motion_penalty: float = 1.0
    """Training loss only: the env's shaping ``motion_penalty·‖x_k − x_{k−1}‖`` (normalised)
    against ringing; the validation and the saved policy's evaluation are unshaped."""
    action_penalty: float = 0.1
    """Training loss only: the env's shaping ``action_penalty·‖a_k − a_{k−1}‖`` (1.0 and 0.1:
    the global study's shaped arm; measured: oscillation 16 instead of 26 mm/s)."""
    smoothing: float = 0.002
    """δ of the training loss (normalised units; 0.002 ≈ 0.27 mm on the quick model's
    133 mm span): the reward −‖d‖ is replaced by −(√(‖d‖² + δ²) − δ), equal to within δ and
    quadratic near the goal (measured: 0.01 ≈ 1.4 mm gave the same steady state with twice
    the oscillation, 12.6 against 6.1 mm/s)."""
    settle_start: int = 0
    """Training loss only: the first step of the horizon's settled part (0: the whole horizon
    weighs the same)."""
    settle_weight: float = 1.0
    """Training loss only: how much more a step from ``settle_start`` on weighs than one of
    the transient before it (the steady-state error is measured on the settled part)."""
    blend_goals: float = 0.5
    """Fraction of episodes whose goal is a blend ``(1 − t)·p_i + t·p_j``, t ~ U(0, ½), of two
    bank positions instead of one: off the reachable surface, as the evaluation's goals are
    (blends of the task's points), so the policy learns to settle nearest to such a goal."""
    moving_goals: float = 0.3
    """Fraction of episodes whose goal moves from the start position to the drawn goal along
    the skew sine of the evaluation's practical reference, over a number of steps drawn from
    a quarter to three quarters of the horizon (then held): the policy meets moving goals, as
    on the skew-sine reference, not only fixed ones."""
    near_starts: float = 0.5
    """Fraction of episodes that start near their goal: from the goal's own command moved by
    up to ``near_radius_mm`` per tendon (uniform), so that part of each batch is about the
    last millimetres of settling instead of the long moves of random start/goal pairs."""
    near_radius_mm: float = 0.5
    """Command offset bound of the near starts (mm of tendon; ~9 mm of tip per mm here)."""
    final_lr_fraction: float = 0.1
    """The cosine schedule's last learning rate, as a fraction of ``learning_rate``."""
    threads: int = 1
    """PyTorch CPU threads while training (the per-step tensors are small: more threads only
    contend, ~10x slower measured on the shared 2-core machine)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.iterations, self.batch, self.horizon, self.history) < 1 or self.evaluations < 2:
            raise TdcrError("iterations, batch, horizon and history must be >= 1, evaluations >= 2")
        if self.goal_bank < 0 or min(self.max_delay_steps, self.action_delay_steps) < 0:
            raise TdcrError("goal_bank and the delays must be >= 0")
        if not 0 <= self.gain_spread < 1 or self.learning_rate <= 0:
            raise TdcrError("gain_spread must lie in [0, 1) and learning_rate be > 0")
        if not 0 <= self.settle_start < self.horizon or self.settle_weight <= 0:
            raise TdcrError("settle_start must lie in [0, horizon) and settle_weight be > 0")
        if not all(0 <= f <= 1 for f in (self.blend_goals, self.moving_goals, self.near_starts)):
            raise TdcrError("blend_goals, moving_goals and near_starts must lie in [0, 1]")
        if self.near_radius_mm < 0:
            raise TdcrError("near_radius_mm must be >= 0")
        if not 0 < self.final_lr_fraction <= 1:
            raise TdcrError("final_lr_fraction must lie in (0, 1]")

    @classmethod
    def for_budget(cls, model_steps: int, evaluations: int, **fields) -> ApgConfig:
        """The config spending about ``model_steps`` simulated env steps (iterations × batch ×
        horizon, at least one iteration) with ``evaluations`` validations: how the pipeline's
        ``sim_expert_steps`` budget reads for this learner."""
        base = cls(**fields)
        iterations = max(1, model_steps // (base.batch * base.horizon))
        return replace(base, iterations=iterations, evaluations=max(2, evaluations))

    def to_dict(self) -> dict:
        data = asdict(self)
        data["net_arch"] = list(self.net_arch)
        return data


def make_actor(config: ApgConfig) -> Actor:
    """The SB3 SAC actor (its layers and names, so its ``state_dict`` is a SAC actor's)."""
    low, high = np.tile(FRAME_LOW, config.history), np.tile(FRAME_HIGH, config.history)
    observation_space = spaces.Box(low, high, dtype=np.float32)
    return Actor(
        observation_space,
        spaces.Box(-1.0, 1.0, (2,), dtype=np.float32),
        net_arch=list(config.net_arch),
        features_extractor=FlattenExtractor(observation_space),
        features_dim=int(low.size),
    )


def torch_frames(
    low: torch.Tensor,
    span: torch.Tensor,
    position_mm: torch.Tensor,
    action: torch.Tensor,
    goal_n: torch.Tensor,
) -> torch.Tensor:
    """:func:`tdcr.envs.reach.observation_frames` in PyTorch (differentiable; tested equal)."""
    position = (position_mm - low) / span
    offset = goal_n - position
    distance = torch.sqrt((offset * offset).sum(-1, keepdim=True))
    direction = offset / distance.clamp_min(1e-12)
    frame = torch.cat([position, action, direction, distance], dim=-1)
    return torch.clamp(
        frame, torch.as_tensor(FRAME_LOW, dtype=frame.dtype), torch.as_tensor(FRAME_HIGH, dtype=frame.dtype)
    )


def torch_rewards(
    low: torch.Tensor,
    span: torch.Tensor,
    position_mm: torch.Tensor,
    goal_n: torch.Tensor,
    weights: torch.Tensor,
    smoothing: float = 1e-6,
) -> torch.Tensor:
    """:func:`tdcr.envs.reach.rewards` (unshaped) in PyTorch: −‖w ∘ (x − x_d)‖ normalised,
    smoothed as −(√(‖·‖² + δ²) − δ) with δ = ``smoothing``: within δ of the reward, and
    quadratic near the goal, so the gradient shrinks as the tip settles instead of keeping
    its size (with the plain norm's constant-size gradient the policy chatters around the goal)."""
    difference = (position_mm - low) / span - goal_n
    return smoothing - torch.sqrt(((weights * difference) ** 2).sum(-1) + smoothing**2)


def horizon_weights(horizon: int, settle_start: int, settle_weight: float) -> np.ndarray:
    """Per-step weights of the training loss, mean 1: 1 before ``settle_start``,
    ``settle_weight`` from it on, all divided by their mean (so the loss keeps the reward's
    scale and the learning rate its meaning)."""
    weights = np.where(np.arange(horizon) < settle_start, 1.0, settle_weight)
    return weights / weights.mean()


@dataclass
class Bank:
    """Start commands and goal positions to draw episodes from (mm)."""

    commands_mm: np.ndarray
    positions_mm: np.ndarray


def goal_bank(
    model: NarxModel, commands_mm: np.ndarray, positions_mm: np.ndarray, config: ApgConfig, rng
) -> Bank:
    """The task's points plus ``goal_bank`` random commands over their range, settled on ``model``."""
    extent = np.max(np.abs(commands_mm), axis=0)
    extra = rng.uniform(-extent, extent, (config.goal_bank, 2))
    settle = round(config.settle_s * TRACKER_RATE_HZ)
    settled = settled_histories(model, extra, settle)[1][:, -1] if len(extra) else np.zeros((0, 3))
    return Bank(np.vstack([commands_mm, extra]), np.vstack([positions_mm, settled]))


class ModelRollout:
    """Differentiable closed-loop episodes of a policy on one or more NARX models."""

    def __init__(
        self, members: list[NarxModel], workspace: Workspace, weights: np.ndarray, config: ApgConfig
    ) -> None:
        self.members, self.config = members, config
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
            "start_offset_mm": np.where(near[:, None], rng.uniform(-radius, radius, (n, 2)), 0.0),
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
        n = config.batch
        start = start_commands(bank, episodes)
        gain = torch.as_tensor(episodes["gain"])[:, None]
        goal_n = (torch.as_tensor(episode_goals(bank, episodes)) - self.low) / self.span
        groups = [np.flatnonzero(episodes["member"] == m) for m in range(len(self.members))]
        lines, position = [], torch.zeros(n, 3, dtype=torch.float64)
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
        start_n = (position - self.low) / self.span
        profile = torch.as_tensor(goal_profile(episodes.get("move", np.zeros(n)), config.horizon))
        path = start_n[:, None] + profile[..., None] * (goal_n - start_n)[:, None]  # (B, H + 1, 3)
        frame = torch_frames(self.low, self.span, position, action, path[:, 0])
        frames = frame[:, None, :].repeat(1, config.history, 1)
        rewards, previous_position, previous_action = [], position, action
        for k in range(1, config.horizon + 1):
            goal_n = path[:, k]
            action = mean_action(actor, frames.reshape(n, -1)).double()
            pending = torch.cat([(action * self.limit * gain)[None], pending[:-1]])
            sent = torch.clamp(pending[delay, rows], -limits, limits)
            position = torch.empty(n, 3, dtype=torch.float64)
            for m, narx in enumerate(self.narx):
                lines[m], position_m = narx.step(lines[m], sent[groups[m]])
                position = position.index_put((torch.as_tensor(groups[m]),), position_m)
            reward = torch_rewards(self.low, self.span, position, goal_n, self.weights, config.smoothing)
            if config.motion_penalty or config.action_penalty:
                motion = smooth_norm((position - previous_position) / self.span)
                reward = reward - config.motion_penalty * motion
                reward = reward - config.action_penalty * smooth_norm(action - previous_action)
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
) -> ApgResult:
    """Train a policy by analytic policy gradients on ``members`` (the first: nominal, whose
    workspace normalises observations) from starts at ``commands_mm`` to goals at
    ``positions_mm`` (the global task's points; plus the random bank); validate with
    ``evaluator``; write the final policy to ``folder/policy.pt`` and the best by validation
    to ``folder/best_policy.pt`` (as SAC runs do), with the config in ``folder/run.json``."""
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
        rollout = ModelRollout(members, workspace, weights, config)
        actor = make_actor(config)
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
        shape = (int(actor.observation_space.shape[0]), 2, list(config.net_arch))
        save_policy(folder / "policy.pt", actor, *shape, file_metadata)
        actor.load_state_dict(best_state)
        path = save_policy(folder / BEST_POLICY, actor, *shape, {**file_metadata, "best_evaluation": best})
        seconds = time.perf_counter() - started
        return ApgResult(path, evaluations, best, seconds, loss.item())
