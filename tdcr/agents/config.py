"""SAC hyperparameters, one typed config saved with every run.

Defaults are Stable Baselines v2's SAC (the thesis used it and gives no values): [64, 64]
networks, learning rate 3e-4, buffer 50,000, batch 64, γ 0.99, τ 0.005, automatic entropy
coefficient and target entropy, learning starts after 100 steps, one gradient step per
environment step (SB2: ``train_freq=1, gradient_steps=1, target_update_interval=1``).
Where SB3 differs from SB2: SB3's SAC has no separate state-value network (it bootstraps
from the twin target Q-networks, the 2019 "SAC v2" formulation), and SB3's own defaults
are [256, 256], a 1e6 buffer and batch 256, which we do not use.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class SacConfig:
    """Hyperparameters of Stable-Baselines3 SAC."""

    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the actor and of each critic."""
    learning_rate: float = 3e-4
    """Adam step size of actor, critics and entropy coefficient."""
    buffer_size: int = 50_000
    """Replay buffer capacity (transitions)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak factor of the target critics."""
    ent_coef: str | float = "auto"
    """Entropy coefficient; ``"auto"`` learns it, ``"auto_0.1"`` learns it from 0.1."""
    target_entropy: str | float = "auto"
    """Target entropy of the automatic coefficient (``"auto"``: −dim(action))."""
    learning_starts: int = 100
    """Environment steps before the first update. During them SB3 (like SB2) acts uniformly
    at random, also after a warm start, unless ``policy_warmup`` is set."""
    policy_warmup: bool = False
    """Act with the (warm-started) policy instead of uniform noise before ``learning_starts``."""
    train_freq: int = 1
    """Environment steps between updates."""
    gradient_steps: int = 1
    """Gradient steps per update: the update-to-data ratio (UTD)."""
    seed: int = 0
    """Seed of network initialisation, exploration noise and the environment."""
    fused_adam: bool = True
    """PyTorch's fused Adam for actor and critics (CPU: ~20 % less time per update than the
    default for-loop Adam; same algorithm)."""
    extra: dict = field(default_factory=dict)
    """Further keyword arguments for ``stable_baselines3.SAC`` (advanced)."""

    def __post_init__(self) -> None:
        if not self.net_arch or any(int(n) < 1 for n in self.net_arch):
            raise ValueError(f"net_arch must be positive layer sizes. Got {self.net_arch}")
        if self.batch_size < 1 or self.buffer_size < self.batch_size:
            raise ValueError("batch_size must be >= 1 and buffer_size >= batch_size")
        if not 0 < self.gamma <= 1 or not 0 < self.tau <= 1:
            raise ValueError("gamma and tau must lie in (0, 1]")
        if self.gradient_steps < 1 or self.train_freq < 1 or self.learning_starts < 0:
            raise ValueError("gradient_steps and train_freq must be >= 1, learning_starts >= 0")

    def sb3_kwargs(self) -> dict:
        """Keyword arguments for ``stable_baselines3.SAC``."""
        return {
            "learning_rate": self.learning_rate,
            "buffer_size": self.buffer_size,
            "batch_size": self.batch_size,
            "gamma": self.gamma,
            "tau": self.tau,
            "ent_coef": self.ent_coef,
            "target_entropy": self.target_entropy,
            "learning_starts": self.learning_starts,
            "train_freq": self.train_freq,
            "gradient_steps": self.gradient_steps,
            "seed": self.seed,
            "policy_warmup": self.policy_warmup,
            "policy_kwargs": {
                "net_arch": list(self.net_arch),
                "optimizer_kwargs": {"fused": True} if self.fused_adam else {},
            },
            "device": "cpu",
            **self.extra,
        }

    def to_dict(self) -> dict:
        data = asdict(self)
        data["net_arch"] = list(self.net_arch)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> SacConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown SAC config key(s) {unknown}; known: {sorted(known)}")
        values = dict(data)
        if "net_arch" in values:
            values["net_arch"] = tuple(values["net_arch"])
        return cls(**values)
