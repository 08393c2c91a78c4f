"""The knobs of analytic-policy-gradient training (:mod:`tdcr.apg.learner`) and the policy
network it trains (the SB3 SAC actor, so that its file warm-starts SAC)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.sac.policies import Actor

from tdcr.control.frames import FrameLayout
from tdcr.errors import TdcrError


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


def make_actor(config: ApgConfig, layout: FrameLayout) -> Actor:
    """The SB3 SAC actor (its layers and names, so its ``state_dict`` is a SAC actor's) for the
    observations of ``layout``'s frames (the model's widths), ``config.history`` of them."""
    low, high = np.tile(layout.low, config.history), np.tile(layout.high, config.history)
    observation_space = spaces.Box(low, high, dtype=np.float32)
    return Actor(
        observation_space,
        spaces.Box(-1.0, 1.0, (layout.n_commands,), dtype=np.float32),
        net_arch=list(config.net_arch),
        features_extractor=FlattenExtractor(observation_space),
        features_dim=int(low.size),
    )
