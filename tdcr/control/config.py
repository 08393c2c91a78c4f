"""The receding-horizon controller's settings (:class:`MpcConfig`) and its solve
statistics (:class:`MpcStats`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from tdcr.errors import TdcrError, check_field_types, check_finite_fields, is_finite_number
from tdcr.plant.channels import Channels


class ConfigValueError(TdcrError):
    """An MPC setting of the wrong type (a string for a number) or not finite."""


@dataclass(frozen=True)
class MpcConfig:
    """Knobs of the receding-horizon controller (units in the field docs)."""

    horizon: int = 20
    """Commands optimised per solve (H; 20 = 0.5 s). It must reach well past the plant's dead
    time (the twin: 0.185 s transport delay + one step of action delay ≈ 8.4 steps): with H = 10
    only the last steps see a command's effect and MPC on the twin goes unstable."""
    max_step_mm: float = 2.0
    """Largest change of a command per step (mm), the safety layer's default rate limit."""
    move_weight: float = 0.05
    """Weight of the squared command change (normalised by the tendon limit) against the
    squared tracking error (normalised coordinates): damps ringing."""
    tracking_weights: tuple[float, ...] | None = None
    """Per-axis weights of the tracking error, one per goal coordinate (the controller refuses
    another number); None: :func:`default_tracking_weights` of the model's goal (the tip's x,
    y, z: 1, 1, 0.2)."""
    iterations: int = 6
    """Levenberg–Marquardt iterations per solve at most."""
    goal_extrapolation_steps: int = 0
    """Track a moving goal ahead of where it is: the goal's velocity (its last change, read
    from the observation's last two frames) carried on for this many steps of the prediction,
    then held; only while the goal moves smoothly (over 0.01 mm a step, its last two changes
    agreeing to 10 % + 0.01 mm: a jump is not carried on, a held goal stays held). 0: the
    current goal held over the horizon, the controller of the current goal alone that the
    protocol's lag bound bounds."""
    tolerance: float = 1e-9
    """Stop when an iteration lowers the cost by less than this (relative)."""
    initial_damping: float = 1e-3
    """Levenberg–Marquardt damping at the first iteration (relative to the normal matrix's scale)."""
    disturbance_gain: float = 0.3
    """Observer gain of the state disturbance in (0, 1]; 0 switches offset-free tracking off."""
    action_delay_steps: int = 0
    """Steps between deciding and sending a command (0 on the model, 1 on the plant backend)."""
    budget_s: float | None = None
    """Wall-clock time per solve (s); None: no limit (deterministic)."""
    difference_mm: float = 1e-4
    """Step of the forward differences of the Jacobian (mm)."""

    def __post_init__(self) -> None:
        check_field_types(self, error=ConfigValueError)
        check_finite_fields(self, error=ConfigValueError)
        if self.horizon < 1 or self.iterations < 1 or self.goal_extrapolation_steps < 0:
            raise ValueError(
                "horizon and iterations must be >= 1, goal_extrapolation_steps >= 0. "
                f"Got {self.horizon}, {self.iterations}, {self.goal_extrapolation_steps}"
            )
        if not self.max_step_mm > 0 or self.move_weight < 0 or not self.difference_mm > 0:
            raise ValueError("max_step_mm and difference_mm must be > 0 and move_weight >= 0")
        if not 0 <= self.disturbance_gain <= 1:
            raise ValueError(f"disturbance_gain must lie in [0, 1]. Got {self.disturbance_gain}")
        if self.action_delay_steps not in (0, 1):
            raise ValueError(
                "action_delay_steps must be 0 (model) or 1 (plant backend): the observed frames "
                f"hold no older commands. Got {self.action_delay_steps}"
            )
        if self.budget_s is not None and not self.budget_s > 0:
            raise ValueError(f"budget_s must be > 0 or None. Got {self.budget_s}")
        weights = self.tracking_weights
        if weights is not None and not (
            isinstance(weights, tuple) and weights and all(is_finite_number(w) and w >= 0 for w in weights)
        ):
            raise ConfigValueError(f"tracking_weights must be a list of finite numbers >= 0. Got {weights!r}")

    def for_channels(self, channels: Channels) -> MpcConfig:
        """This config with its tracking weights resolved for a model of ``channels`` (its goal
        coordinates; unchanged when the weights are given)."""
        if self.tracking_weights is not None:
            return self
        goal = channels.output_names[: channels.goal_width]
        return replace(self, tracking_weights=default_tracking_weights(goal))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class MpcStats:
    """What the solves cost and how they ended."""

    solve_s: list[float] = field(default_factory=list)
    """Wall-clock time per call of :meth:`MpcController.act_batch` (s)."""
    cpu_s: list[float] = field(default_factory=list)
    """CPU time of the calling thread per call (s): the solve's cost, whatever else the
    machine runs (on a loaded machine the wall-clock time also holds the waits)."""
    iterations: list[int] = field(default_factory=list)
    """Accepted iterations per environment and solve."""
    overruns: int = 0
    """Solves that did not finish one iteration within the budget (warm start applied)."""
    failures: int = 0
    """Solves that failed numerically (warm start applied)."""

    def summary(self) -> dict:
        times = np.asarray(self.solve_s) * 1e3
        return {
            "solves": len(self.solve_s),
            "solve_median_ms": float(np.median(times)) if len(times) else 0.0,
            "solve_p99_ms": float(np.percentile(times, 99)) if len(times) else 0.0,
            "solve_max_ms": float(times.max()) if len(times) else 0.0,
            "solve_cpu_median_ms": float(np.median(self.cpu_s) * 1e3) if self.cpu_s else 0.0,
            "solve_cpu_p99_ms": float(np.percentile(self.cpu_s, 99) * 1e3) if self.cpu_s else 0.0,
            "mean_iterations": float(np.mean(self.iterations)) if self.iterations else 0.0,
            "overruns": self.overruns,
            "failures": self.failures,
        }


BACKBONE_AXIS = "z"
"""The tracker's coordinate along the backbone at rest (the twin's and the bench's)."""
BACKBONE_WEIGHT = 0.2
"""MPC's default tracking weight of :data:`BACKBONE_AXIS` (:func:`default_tracking_weights`)."""


def default_tracking_weights(goal: tuple[str, ...]) -> tuple[float, ...]:
    """MPC's tracking weights for the goal coordinates named ``goal``: 1 each, and
    :data:`BACKBONE_WEIGHT` for the coordinate along the backbone (``z``) where there is one, so
    that x and y lead. The endoscope's two tendon pairs cannot place three coordinates: on the
    plant z follows from x and y, and weighted fully the model's z gain, wrong on the plant, sets
    the x–y trade-off (twin: step-reference steady-state error 5.3 mm with 1, 1, 1 against 2.7
    mm). On two sections, where four motors could place z, z is still where the NARX errs most:
    1, 1, 1 settled 1.14 mm against 0.73 mm (quick model, benchmarks/RESULTS.md). Any other
    goal (a system identified from other signals): 1 each."""
    return tuple(BACKBONE_WEIGHT if name == BACKBONE_AXIS else 1.0 for name in goal)
