"""The evaluation protocol (thesis §3.5.2, figs. 4.11, 4.12, 4.17).

Two references visit 12 goals near, but not equal to, the training points, 5 s each
(60 s): the *step* reference jumps between goals; the *practical* reference moves between
them along skew sines, like a joystick. A deterministic policy (the mean action) follows
each reference from the neutral pose; the metrics are defined here once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from tdcr.envs.backends import Backend
from tdcr.envs.reach import ReachEnv
from tdcr.envs.tasks import TrackTask
from tdcr.errors import TdcrError
from tdcr.plant.config import TRACKER_RATE_HZ

STEPS_PER_GOAL = 200
SETTLE_WINDOW = 40
"""Steady-state error: the last 1 s (40 samples) at each goal."""
OSCILLATION_WINDOW = 80
"""Oscillation index: the last 2 s at each goal."""


def snake_order(n_points: int) -> list[int]:
    """Visit a √n × √n grid (row-major indices) row by row, reversing every other row."""
    side = round(np.sqrt(n_points))
    if side * side != n_points:
        return list(range(n_points))
    rows = [list(range(r * side, (r + 1) * side)) for r in range(side)]
    return [i for r, row in enumerate(rows) for i in (row if r % 2 == 0 else row[::-1])]


def evaluation_goals(points_mm: np.ndarray, n_goals: int = 12, blend: float = 0.25) -> np.ndarray:
    """Goals near but not equal to the training points.

    The points are toured in snake order (cyclically); goal i lies ``blend`` of the way
    from tour point i to tour point i + 1.
    """
    points = np.asarray(points_mm, dtype=float)
    tour = points[snake_order(len(points))]
    index = np.arange(n_goals)
    return (1 - blend) * tour[index % len(tour)] + blend * tour[(index + 1) % len(tour)]


def step_reference(goals_mm: np.ndarray, steps_per_goal: int = STEPS_PER_GOAL) -> np.ndarray:
    """Each goal held for ``steps_per_goal`` samples."""
    return np.repeat(goals_mm, steps_per_goal, axis=0)


def skew_sine(tau: np.ndarray) -> np.ndarray:
    """The skew-sine (cycloidal) profile 0 → 1 with zero slope at both ends: τ − sin(2πτ)/2π."""
    return tau - np.sin(2 * np.pi * tau) / (2 * np.pi)


def skew_sine_reference(
    goals_mm: np.ndarray,
    start_mm: np.ndarray,
    steps_per_goal: int = STEPS_PER_GOAL,
    move_fraction: float = 0.5,
) -> np.ndarray:
    """From ``start_mm`` through every goal: a skew-sine move over the first ``move_fraction``
    of each goal's slot, then a hold (the same goals and timing as the step reference)."""
    move = max(1, round(move_fraction * steps_per_goal))
    profile = np.concatenate([skew_sine(np.arange(1, move + 1) / move), np.ones(steps_per_goal - move)])
    segments, previous = [], np.asarray(start_mm, dtype=float)
    for goal in goals_mm:
        segments.append(previous + profile[:, None] * (goal - previous))
        previous = goal
    return np.concatenate(segments)


@dataclass
class Rollout:
    """One evaluation rollout."""

    reference_mm: np.ndarray
    """Goals (T, goal_width): the tip's coordinates."""
    positions_mm: np.ndarray
    """Every tracked coordinate (T, n_outputs), the tip's first."""
    actions: np.ndarray
    rewards: np.ndarray
    steps_per_goal: int
    rate_hz: float = TRACKER_RATE_HZ
    """Samples per second (the backend's tracker rate): tip speeds and time axes."""
    safe_stops: int = 0
    """Safe stops of the plant's safety layer during the rollout: each reset the plant to
    neutral, and the rollout went on from there (what the tip really did)."""
    goal_names: tuple[str, ...] = ()
    """Names of the goal's coordinates (the backend's outputs), for plots; () for none."""

    @property
    def tip_mm(self) -> np.ndarray:
        """The tip's path (T, goal_width): the positions' goal coordinates."""
        return self.positions_mm[:, : self.reference_mm.shape[1]]

    @property
    def errors_mm(self) -> np.ndarray:
        return np.linalg.norm(self.tip_mm - self.reference_mm, axis=1)

    def metrics(self) -> dict:
        """Tracking metrics (mm), each defined once here.

        * ``mean_error_mm`` / ``rms_error_mm``: over the whole rollout.
        * ``steady_state_error_mm``: mean error over the last 1 s at each goal.
        * ``overshoot_mm``: per goal, how far the tip went past the goal along the direction it
          came from (0 if never past), averaged over goals.
        * ``oscillation_index_mm_s``: per goal, the RMS tip speed over the last 2 s of its
          slot, averaged; a settled tip scores ≈ 0, a ringing one its ringing speed.
        * ``return``: sum of rewards.
        * ``safe_stops``: how often the safety layer stopped the plant (0 on the model).
        """
        errors = self.errors_mm
        n_goals = len(errors) // self.steps_per_goal
        slots = [slice(g * self.steps_per_goal, (g + 1) * self.steps_per_goal) for g in range(n_goals)]
        steady = [errors[s][-SETTLE_WINDOW:].mean() for s in slots]
        tip = self.tip_mm
        speeds = np.linalg.norm(np.diff(tip, axis=0), axis=1) * self.rate_hz
        oscillation = [np.sqrt(np.mean(speeds[s.stop - OSCILLATION_WINDOW : s.stop - 1] ** 2)) for s in slots]
        overshoot = []
        for g, s in enumerate(slots):
            goal = self.reference_mm[s.stop - 1]
            start = tip[s.start - 1] if g > 0 else tip[0]
            direction = goal - start
            length = np.linalg.norm(direction)
            if length < 1e-9:
                overshoot.append(0.0)
                continue
            past = (tip[s] - goal) @ (direction / length)
            overshoot.append(float(max(0.0, past.max())))
        return {
            "mean_error_mm": float(errors.mean()),
            "rms_error_mm": float(np.sqrt(np.mean(errors**2))),
            "steady_state_error_mm": float(np.mean(steady)),
            "overshoot_mm": float(np.mean(overshoot)),
            "oscillation_index_mm_s": float(np.mean(oscillation)),
            "return": float(self.rewards.sum()),
            "safe_stops": self.safe_stops,
        }


Policy = Callable[[np.ndarray], np.ndarray]
"""Observation → action in [-1, 1] per motor (deterministic)."""


def rollout(
    policy: Policy,
    backend: Backend,
    reference_mm: np.ndarray,
    reward_weights=None,
    steps_per_goal: int = STEPS_PER_GOAL,
    **env_kwargs,
) -> Rollout:
    """Follow ``reference_mm`` (T, goal_width) from the neutral pose with ``policy``
    (``reward_weights``: one per goal coordinate; None: all 1)."""
    weights = None if reward_weights is None else np.asarray(reward_weights)
    env = ReachEnv(backend, TrackTask(reference_mm, reward_weights=weights), **env_kwargs)
    # Unseeded: a seeded reset would return the twin to its initial state, and an evaluator
    # shares the training plant, whose memory it must keep (the track task draws nothing).
    observation, _ = env.reset()
    positions, actions, rewards, safe_stops = [], [], [], 0
    for _ in range(len(reference_mm)):
        action = np.asarray(policy(observation), dtype=float)
        observation, reward, _, _, info = env.step(action)
        positions.append(info["position_mm"])
        actions.append(action)
        rewards.append(reward)
        safe_stops += info.get("safe_stop") is not None
    return Rollout(
        np.asarray(reference_mm),
        np.array(positions),
        np.array(actions),
        np.array(rewards),
        steps_per_goal,
        backend.rate_hz,
        safe_stops,
        backend.channels.output_names[: backend.channels.goal_width],
    )


def plot_rollout(result: Rollout, path: Path, title: str) -> Path:
    """Each goal coordinate (the endoscope's x, y, z) against the reference and the error
    norm (figs. 4.11, 4.12)."""
    from tdcr.plotting import new_figure, save_figure

    width = result.reference_mm.shape[1]
    names = result.goal_names or tuple(f"goal {i + 1}" for i in range(width))
    figure, axes = new_figure(width + 1, 1, width_in=9, height_in=2 * (width + 1))
    t = np.arange(len(result.positions_mm)) / result.rate_hz
    for i, axis in enumerate(names):
        axes[i].plot(t, result.reference_mm[:, i], "k--", lw=0.8, label="reference")
        axes[i].plot(t, result.tip_mm[:, i], lw=0.9, label="tip")
        axes[i].set_ylabel(f"{axis} (mm)")
        axes[i].grid(alpha=0.3)
    metrics = result.metrics()
    axes[width].plot(t, result.errors_mm, color="C3", lw=0.8)
    axes[width].set(ylabel="error (mm)", xlabel="time (s)")
    axes[width].grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title(
        f"{title}: RMS {metrics['rms_error_mm']:.1f} mm, steady state "
        f"{metrics['steady_state_error_mm']:.1f} mm, oscillation {metrics['oscillation_index_mm_s']:.0f}"
        " mm/s",
        fontsize=9,
    )
    return save_figure(figure, path)


def goal_evaluator(
    backend: Backend, goal_mm: np.ndarray, reward_weights=None, steps: int = STEPS_PER_GOAL
) -> Callable[[Policy], dict]:
    """Evaluator of a local policy: one deterministic episode from neutral to ``goal_mm``.

    Its ``score_mm`` is the steady-state error (last 1 s), the thesis's local criterion.
    """
    reference = np.tile(np.asarray(goal_mm, dtype=float), (steps, 1))

    def evaluate(policy: Policy) -> dict:
        metrics = rollout(policy, backend, reference, reward_weights, steps_per_goal=steps).metrics()
        return {"score_mm": metrics["steady_state_error_mm"], **metrics}

    return evaluate


@dataclass(frozen=True)
class ReferenceEvaluator:
    """Evaluator that follows ``reference_mm``; ``score_mm`` is the RMS tracking error."""

    backend: Backend
    reference_mm: np.ndarray
    reward_weights: np.ndarray | None = None
    """One per goal coordinate; None: all 1."""
    steps_per_goal: int = STEPS_PER_GOAL

    def __call__(self, policy: Policy) -> dict:
        run = rollout(policy, self.backend, self.reference_mm, self.reward_weights, self.steps_per_goal)
        metrics = run.metrics()
        return {"score_mm": metrics["rms_error_mm"], **metrics}


def reference_evaluator(
    backend: Backend,
    reference_mm: np.ndarray,
    reward_weights=None,
    steps_per_goal: int = STEPS_PER_GOAL,
) -> ReferenceEvaluator:
    """Evaluator that follows a reference; ``score_mm`` is the RMS tracking error."""
    return ReferenceEvaluator(backend, np.asarray(reference_mm, dtype=float), reward_weights, steps_per_goal)


Reference = Literal["step", "skew"]


def thesis_reference(backend_kind: str) -> Reference:
    """The reference the thesis evaluated a global policy on: in simulation the step reference
    (the validation trajectory, §3.5.2, figs. 4.10, 4.11), on the plant the skew-sine one built
    from the points measured there (§3.5.4, fig. 4.17: "the evaluation trajectory is
    constructed out of this same list, using skew sines")."""
    return "skew" if backend_kind == "plant" else "step"


def global_reference(kind: Reference, goals_mm: np.ndarray, start_mm: np.ndarray) -> np.ndarray:
    """The 12-goal evaluation reference of a global policy: ``step`` or ``skew`` (from ``start_mm``)."""
    if kind == "step":
        return step_reference(goals_mm)
    if kind == "skew":
        return skew_sine_reference(goals_mm, start_mm)
    raise TdcrError(f"an evaluation reference is 'step' or 'skew'. Got {kind!r}")
