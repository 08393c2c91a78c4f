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

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Literal

from tdcr.errors import TdcrError, check_field_types, check_finite_fields, refuse_unknown_keys


class JsonConfig:
    """``to_dict``/``from_dict`` of a frozen config dataclass whose one tuple field travels as a
    JSON list; unknown keys are refused with the known ones listed."""

    TUPLE_FIELD: ClassVar[str]
    WHAT: ClassVar[str]

    def to_dict(self) -> dict:
        data = asdict(self)
        data[self.TUPLE_FIELD] = list(data[self.TUPLE_FIELD])
        return data

    @classmethod
    def from_dict(cls, data: dict):
        refuse_unknown_keys(data, (f.name for f in fields(cls)), f"unknown {cls.WHAT} key(s)")
        values = dict(data)
        if cls.TUPLE_FIELD in values:
            values[cls.TUPLE_FIELD] = as_tuple(values[cls.TUPLE_FIELD], f"{cls.WHAT} {cls.TUPLE_FIELD}")
        return cls(**values)


def as_tuple(value, what: str) -> tuple:
    """A JSON list as a tuple; anything else, a string included (``"64,64"``, a likely slip
    for a list), is refused with the list it probably meant as the example."""
    if isinstance(value, str) or not isinstance(value, list | tuple):
        raise TdcrError(f"{what} must be a JSON list, e.g. {json.dumps(meant_list(value))}. Got {value!r}")
    return tuple(value)


def meant_list(value) -> list:
    """The JSON list a scalar probably stood for: ``"64,64"`` → ``[64, 64]``, ``64`` → ``[64]``."""
    if not isinstance(value, str):
        return [value]
    parts = [part.strip() for part in value.split(",") if part.strip()]
    return [int(part) if part.lstrip("-").isdigit() else part for part in parts]


_AUTO_START = {"ent_coef": " or 'auto_<initial value>'", "target_entropy": ""}


def _is_auto(value: str, allow_start: bool) -> bool:
    """``"auto"``, or with ``allow_start`` ``"auto_<positive number>"`` (SB3's spelling)."""
    if value == "auto":
        return True
    head, _, start = value.partition("_")
    try:
        return allow_start and head == "auto" and float(start) > 0
    except ValueError:
        return False


@dataclass(frozen=True)
class SacConfig(JsonConfig):
    """Hyperparameters of Stable-Baselines3 SAC."""

    TUPLE_FIELD: ClassVar[str] = "net_arch"
    WHAT: ClassVar[str] = "SAC config"

    algorithm: Literal["sac", "crossq"] = "sac"
    """``sac``: SB3's SAC; ``crossq``: sb3-contrib's CrossQ (batch-renormalised critics without
    target networks, Bhatt et al. 2024; ``tau`` and ``policy_warmup`` do not apply)."""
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
    learner: Literal["sb3", "fused"] = "sb3"
    """SAC's gradient steps: ``sb3``, Stable-Baselines3's ``SAC.train``; ``fused``, the same
    update with less work per step (:mod:`tdcr.sac.fused`: same samples, same random
    draws, equal to float rounding; measured in ``benchmarks/learner_speed.py``)."""
    smoothness_temporal: float = 0.0
    """CAPS temporal smoothness λ_T (Mysore et al. 2021): the actor's loss gains
    λ_T·E‖μ(s) − μ(s')‖ over the batch's transitions, μ the deterministic action in [−1, 1],
    so an action that jumps from one step to the next costs. 0: off. Needs learner ``fused``."""
    smoothness_spatial: float = 0.0
    """CAPS spatial smoothness λ_S: the actor's loss gains λ_S·E‖μ(s) − μ(s + σε)‖ (σ =
    ``smoothness_noise``), so nearly equal observations get nearly equal actions. 0: off."""
    smoothness_noise: float = 0.02
    """σ of the spatial smoothness term, in observation units (positions normalised to the
    workspace: 0.02 ≈ 1.3 mm laterally)."""
    fused_adam: bool = True
    """PyTorch's fused Adam for actor and critics (CPU: ~20 % less time per update than the
    default for-loop Adam; same algorithm)."""
    extra: dict = field(default_factory=dict)
    """Further keyword arguments for ``stable_baselines3.SAC`` (advanced)."""

    def __post_init__(self) -> None:
        check_field_types(self, f"{self.WHAT}: ")
        check_finite_fields(self, f"{self.WHAT}: ")
        if not self.net_arch or any(n < 1 for n in self.net_arch):
            raise TdcrError(f"net_arch must be positive layer sizes. Got {self.net_arch}")
        if self.batch_size < 1 or self.buffer_size < self.batch_size:
            raise TdcrError("batch_size must be >= 1 and buffer_size >= batch_size")
        if not 0 < self.gamma <= 1 or not 0 < self.tau <= 1:
            raise TdcrError("gamma and tau must lie in (0, 1]")
        if self.gradient_steps < 1 or self.train_freq < 1 or self.learning_starts < 0:
            raise TdcrError("gradient_steps and train_freq must be >= 1, learning_starts >= 0")
        if self.algorithm not in ("sac", "crossq"):
            raise TdcrError(f"algorithm must be 'sac' or 'crossq'. Got {self.algorithm!r}")
        if self.learner not in ("sb3", "fused"):
            raise TdcrError(f"learner must be 'sb3' or 'fused'. Got {self.learner!r}")
        if self.learner == "fused" and self.algorithm != "sac":
            raise TdcrError("learner 'fused' is SAC's update; CrossQ runs with learner 'sb3'")
        if min(self.smoothness_temporal, self.smoothness_spatial) < 0 or not self.smoothness_noise > 0:
            raise TdcrError("smoothness_temporal and smoothness_spatial must be >= 0, smoothness_noise > 0")
        if (self.smoothness_temporal or self.smoothness_spatial) and self.learner != "fused":
            raise TdcrError(
                "action smoothness is a term of the fused learner's actor loss: set learner 'fused'"
            )
        if not self.learning_rate > 0:
            raise TdcrError(f"learning_rate must be > 0. Got {self.learning_rate!r}")
        for name in ("ent_coef", "target_entropy"):
            value = getattr(self, name)
            if isinstance(value, str) and not _is_auto(value, allow_start=name == "ent_coef"):
                raise TdcrError(f"{name} must be a number or 'auto'{_AUTO_START[name]}. Got {value!r}")

    def sb3_kwargs(self) -> dict:
        """Keyword arguments for ``stable_baselines3.SAC`` (or ``sb3_contrib.CrossQ``)."""
        kwargs = {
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
            "learner": self.learner,
            "policy_kwargs": {
                "net_arch": list(self.net_arch),
                "optimizer_kwargs": {"fused": True} if self.fused_adam else {},
            },
            "device": "cpu",
            **self.extra,
        }
        if self.algorithm == "crossq":
            del kwargs["tau"], kwargs["policy_warmup"], kwargs["learner"]
        return kwargs


@dataclass(frozen=True)
class WarmStartConfig(JsonConfig):
    """How prior knowledge from the model enters a SAC run on the plant, beyond the thesis's
    actor-only warm start. Every field's default leaves SAC as it is (the thesis's arms).

    The ideas: RLPD (Ball et al. 2023: prior data sampled alongside online data, LayerNorm
    critics, UTD > 1), WSRL/Cal-QL (a critic that knows the prior before the actor is
    trained), jump-start RL (Uchendu et al. 2023: a guide acts first) and residual RL
    (Johannink et al. 2019: learn a correction on top of a base policy).
    """

    TUPLE_FIELD: ClassVar[str] = "prior_data"
    WHAT: ClassVar[str] = "warm-start config"

    initial_action_std: float | None = None
    """Exploration std of the warm-started actor (Gaussian before tanh; actions in [-1, 1]).
    Cloning trains only the mean: the untouched std head gives σ ≈ 1, which explores over the
    whole range and buries a precise prior. None: keep the actor's std."""
    prior_data: tuple[str, ...] = ()
    """Parquet transition files (the demonstrations schema of :mod:`tdcr.imitation.clone`) kept
    in a second buffer and sampled with the online data."""
    prior_fraction: float = 0.5
    """Share of every batch drawn from the prior data (RLPD: 0.5)."""
    critic_layer_norm: bool = False
    """LayerNorm after each hidden layer of the critics (RLPD, DroQ)."""
    critic_dropout: float = 0.0
    """Dropout probability in the critics' hidden layers (DroQ: 0.01)."""
    critic_pretrain_steps: int = 0
    """Critic-only TD steps on the prior data under the initial actor, before the first plant
    step (the critics learn the soft value of the initial actor on the prior's states)."""
    critic_only_steps: int = 0
    """Plant steps from the start during which updates train the critics only; the actor
    keeps acting as the prior meanwhile (WSRL's warm-up)."""
    prior_regularisation: float = 0.0
    """Weight β of ‖μ(s) − μ₀(s)‖², the squared distance of the actor's mean action from the
    initial (warm-started) actor's, minimised in one extra actor step per plant step (after
    that step's ``gradient_steps`` SAC updates) on a replay batch (behaviour regularisation
    towards the prior, as in TD3+BC or kickstarting). A residual agent without an initial
    actor is pulled towards no correction (its guide alone). 0: off."""
    prior_pull: Literal["plant_step", "update"] = "plant_step"
    """When the pull towards the prior acts: ``plant_step``, one extra actor step per plant
    step (above); ``update``, a term of every actor update's loss (at UTD k, k pulls per plant
    step; needs SAC's ``learner="fused"``)."""
    prior_anneal_steps: int = 0
    """β falls linearly from ``prior_regularisation`` to 0 over this many plant steps, so the
    prior guides the start and SAC alone refines the end; 0: constant β."""
    guide: Literal["none", "residual", "jump_start"] = "none"
    """Use the guide policy as a base (``residual``: executed action = guide + scale·agent,
    the agent's mean starts at 0) or as a first actor (``jump_start``: the guide acts for the
    first ``jump_start_steps`` of each episode, shrinking to 0)."""
    residual_scale: float = 0.25
    """Residual: the agent's action range as a fraction of the full range."""
    jump_start_steps: int = 150
    """Jump start: steps of each episode the guide acts at the start of training."""
    jump_start_until: int = 10_000
    """Jump start: plant steps after which the guide no longer acts (linear shrink)."""

    def __post_init__(self) -> None:
        check_field_types(self, f"{self.WHAT}: ")
        check_finite_fields(self, f"{self.WHAT}: ")
        if self.initial_action_std is not None and not self.initial_action_std > 0:
            raise TdcrError(f"initial_action_std must be > 0. Got {self.initial_action_std}")
        if not 0 <= self.prior_fraction <= 1:
            raise TdcrError(f"prior_fraction must lie in [0, 1]. Got {self.prior_fraction}")
        if not 0 <= self.critic_dropout < 1:
            raise TdcrError(f"critic_dropout must lie in [0, 1). Got {self.critic_dropout}")
        if (
            min(
                self.critic_pretrain_steps,
                self.critic_only_steps,
                self.jump_start_steps,
                self.prior_anneal_steps,
            )
            < 0
        ):
            raise TdcrError(
                "critic_pretrain_steps, critic_only_steps, jump_start_steps and prior_anneal_steps "
                "must be >= 0"
            )
        if self.prior_pull not in ("plant_step", "update"):
            raise TdcrError(f"prior_pull must be 'plant_step' or 'update'. Got {self.prior_pull!r}")
        if self.guide not in ("none", "residual", "jump_start"):
            raise TdcrError(f"guide must be 'none', 'residual' or 'jump_start'. Got {self.guide!r}")
        if not 0 < self.residual_scale <= 1 or self.jump_start_until < 1:
            raise TdcrError("residual_scale must lie in (0, 1] and jump_start_until be >= 1")
        if self.prior_regularisation < 0:
            raise TdcrError(f"prior_regularisation must be >= 0. Got {self.prior_regularisation}")
        if self.guide == "residual" and self.prior_data:
            raise TdcrError("prior data holds full actions; a residual agent's actions are corrections")
        if self.critic_pretrain_steps and not self.prior_data:
            raise TdcrError("critic_pretrain_steps needs prior_data to pretrain on")

    @property
    def regularised_critics(self) -> bool:
        return self.critic_layer_norm or self.critic_dropout > 0


@dataclass(frozen=True)
class SacRun:
    """What defines a SAC run: ``run.json`` records it, a resume must repeat it."""

    sac: SacConfig
    total_steps: int
    """Environment steps of the whole run."""
    schedule: list[int]
    """Environment steps of the deterministic evaluations."""
    warm: WarmStartConfig = field(default_factory=WarmStartConfig)
    init_policy: Path | None = None
    """Policy file whose weights initialise the actor (None: random)."""
    guide: Path | None = None
    """Policy file, or MPC controller file, of the residual base or jump-start guide."""

    def record(self) -> dict[str, Any]:
        """The run-defining values as ``run.json`` records them."""
        return {
            "sac": self.sac.to_dict(),
            "warm_start": self.warm.to_dict(),
            "total_steps": self.total_steps,
            "schedule": list(self.schedule),
            "init": str(self.init_policy or "random"),
            "guide": str(self.guide) if self.guide else None,
        }
