"""Assemble backend, task, environment and evaluator for a training or evaluation run."""

from __future__ import annotations

import json
from dataclasses import MISSING, Field, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

from tdcr.control.frames import FrameLayout
from tdcr.envs import (
    ENV_ID,
    Backend,
    GlobalTask,
    LocalTask,
    NarxBackend,
    PlantBackend,
    RandomisedNarxBackend,
    TrackTask,
)
from tdcr.envs.evaluation import (
    Reference,
    evaluation_goals,
    global_reference,
    goal_evaluator,
    reference_evaluator,
    skew_sine_reference,
    thesis_reference,
)
from tdcr.envs.reach import check_joint_penalty
from tdcr.envs.registration import (
    check_goal,
    default_local_command,
    grid_points,
    neutral_command,
    reward_weights,
    settled_position,
    tip_of,
)
from tdcr.errors import TdcrError
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS
from tdcr.plant import Channels
from tdcr.plant.config import TwinConfig
from tdcr.plant.factory import build_plant, plant_channels, plant_config_from_dict
from tdcr.plant.safety import SafetyConfig, safe_plant
from tdcr.sysid.narx import NarxModel

CHOICES = {
    "backend": ("model", "plant"),
    "task": ("local", "global", "track"),
    "invalid_mode": ("extrapolate", "valid_only"),
}
"""RunSpec fields with a fixed set of values."""


@dataclass(frozen=True)
class RunSpec:
    """Where a policy runs and what it is asked to do."""

    backend: Literal["model", "plant"] = "model"
    model_path: str | None = None
    """NARX model file (model backend)."""
    ensemble_paths: tuple[str, ...] = ()
    """Model backend: further NARX model files; with them (or with ``randomise_delay_steps``
    or ``randomise_gain``) each episode draws its model, delay and gain (domain randomisation)."""
    randomise_delay_steps: int = 0
    """Model backend: largest action delay (steps) drawn per episode (0..this; replaces
    ``action_delay_steps`` when randomising)."""
    randomise_gain: float = 0.0
    """Model backend: tendon gain drawn per episode from [1 − g, 1 + g]."""
    randomisation_seed: int = 0
    """Seed of the draws of the randomised model backend."""
    twin_config: dict = field(default_factory=dict)
    """Plant config fields (plant backend): TwinConfig's, or a bench's with ``"kind": "bench"``."""
    task: Literal["local", "global", "track"] = "local"
    goal_mm: tuple[float, ...] | None = None
    """Local goal, one value per coordinate of the tip (the endoscope's x, y, z); default: where
    the backend's tip settles at ``DEFAULT_LOCAL_COMMAND_MM`` on every motor."""
    grid: int = GRID_POINTS
    """Global/track: points per axis of the command grid whose settled positions are the targets."""
    grid_extent: float = GRID_EXTENT
    """Fraction of the tendon limit the grid spans: by default the experts' grid (one
    definition, :data:`tdcr.experts.points.GRID_EXTENT`)."""
    evaluation_reference: Reference | None = None
    """Global task: the reference its evaluations follow (``step`` or ``skew``); None: the
    thesis's, step on the model (§3.5.2) and skew-sine on the plant (§3.5.4)."""
    reward_axes: str = "xyz"
    """Goal coordinates rewarded, by the backend's output names: for names of one letter (the
    endoscope's x, y, z) the letters (the global plant policy of the thesis: ``xz``), else
    names separated by commas (``"y1,y3"``)."""
    invalid_mode: Literal["extrapolate", "valid_only"] = "extrapolate"
    action_delay_steps: int | None = None
    """None: 1 on the plant (the thesis's synchronisation), 0 on the model."""
    motion_penalty: float = 0.0
    action_penalty: float = 0.0
    joint_motion_penalty: float = 0.0
    """The thesis's multi-section reward (§6.1: "a penalty for joint motion, which would
    prevent the first link from moving unnecessarily"): the reward loses this much per
    normalised unit (1 = the workspace's span) of the second sensor's displacement per step,
    ``λ·‖p_k − p_{k−1}‖``, p the outputs after the tip's. Needs a backend with a second
    sensor; 0: off."""
    safety_max_step_mm: float = SafetyConfig.max_step_mm
    """Plant: the safety layer's rate limit per tracker period (mm); the one default is
    :attr:`SafetyConfig.max_step_mm` (16 mm, the full range: why in its docstring). The layer
    always holds non-finite commands, clips to ±8 mm and stops safely on excess tension, a
    non-finite reading or a lost tracker (which ends the episode)."""

    def __post_init__(self) -> None:
        """Refuse a spec that cannot run, naming the field (a JSON list becomes a tuple)."""
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise TdcrError(f"RunSpec.{name} must be one of {list(allowed)}. Got {getattr(self, name)!r}")
        if self.backend == "model" and not self.model_path:
            raise TdcrError("RunSpec.model_path: the model backend needs a NARX model file (--model PATH)")
        if not isinstance(self.reward_axes, str) or not self.reward_axes:
            raise TdcrError(
                f"RunSpec.reward_axes must name the goal coordinates rewarded. Got {self.reward_axes!r}"
            )
        object.__setattr__(self, "ensemble_paths", tuple(self.ensemble_paths))
        if self.goal_mm is not None:
            try:
                goal = np.asarray(self.goal_mm, dtype=float)
            except (TypeError, ValueError):
                goal = np.full(0, np.nan)
            if goal.ndim != 1 or len(goal) == 0 or not np.all(np.isfinite(goal)):
                raise TdcrError(f"RunSpec.goal_mm must be finite numbers (mm). Got {self.goal_mm!r}")
            object.__setattr__(self, "goal_mm", tuple(float(v) for v in goal))
        counts = {"grid": (self.grid, 1), "randomise_delay_steps": (self.randomise_delay_steps, 0)}
        if self.action_delay_steps is not None:
            counts["action_delay_steps"] = (self.action_delay_steps, 0)
        for name, (value, least) in counts.items():
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise TdcrError(f"RunSpec.{name} must be an integer >= {least}. Got {value!r}")
        ranges = {
            "grid_extent": (self.grid_extent, lambda v: 0 < v <= 1, "in (0, 1]"),
            "randomise_gain": (self.randomise_gain, lambda v: 0 <= v < 1, "in [0, 1)"),
            "motion_penalty": (self.motion_penalty, lambda v: v >= 0, ">= 0"),
            "action_penalty": (self.action_penalty, lambda v: v >= 0, ">= 0"),
            "joint_motion_penalty": (self.joint_motion_penalty, lambda v: v >= 0, ">= 0"),
            "safety_max_step_mm": (self.safety_max_step_mm, lambda v: v > 0, "> 0"),
        }
        for name, (value, holds, what) in ranges.items():
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and np.isfinite(value) and holds(value)):
                raise TdcrError(f"RunSpec.{name} must be a finite number {what}. Got {value!r}")
        if self.backend == "plant":  # its widths are known without building it: check them now
            self.check_widths(
                plant_channels(plant_config_from_dict(self.twin_config, source="RunSpec.twin_config"))
            )

    def check_widths(self, channels: Channels) -> None:
        """Refuse a goal, rewarded axes or a joint-motion penalty that the backend of ``channels``
        cannot have, naming the field (the model backend's widths are known once it is loaded)."""
        if self.goal_mm is not None:
            check_goal(self.goal_mm, channels, "RunSpec.goal_mm")
        reward_weights(self.reward_axes, channels)
        try:
            check_joint_penalty(FrameLayout.of(channels), channels.output_names, self.joint_motion_penalty)
        except TdcrError as error:
            raise TdcrError(f"RunSpec.{error}") from None

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def channels(self) -> Channels:
        """The channels of the backend this spec runs on, without building it: the model file's
        (read from it) or the plant's (from its config)."""
        if self.backend == "model":
            return NarxModel.load(Path(self.model_path)).channels
        return plant_channels(plant_config_from_dict(self.twin_config, source="RunSpec.twin_config"))

    @property
    def reward_weights(self) -> np.ndarray:
        """The reward's weights, one per goal coordinate of this spec's backend
        (:attr:`Assembled.reward_weights` once assembled)."""
        return reward_weights(self.reward_axes, self.channels)


def _default(spec_field: Field) -> Any:
    return spec_field.default_factory() if spec_field.default is MISSING else spec_field.default


def run_spec_defaults(twin_config: dict) -> dict:
    """RunSpec's defaults as a record holds them, ``twin_config`` a twin's defaults where the
    recorded plant is a twin (what a field added to either after a run started counts as)."""
    defaults = json.loads(json.dumps({f.name: _default(f) for f in fields(RunSpec)}))
    if twin_config and twin_config.get("kind", "twin") == "twin":
        defaults["twin_config"] = TwinConfig().to_dict()
    return defaults


def make_backend(spec: RunSpec, plant=None) -> Backend:
    """The dynamics for ``spec`` (a given ``plant`` is shared, as a bench would be; its widths
    are checked against the spec's goal when the env is assembled)."""
    if spec.backend == "model":
        delay = spec.action_delay_steps or 0
        if not (spec.ensemble_paths or spec.randomise_delay_steps or spec.randomise_gain):
            return NarxBackend(NarxModel.load(Path(spec.model_path)), action_delay_steps=delay)
        members = [
            NarxBackend(NarxModel.load(Path(path))) for path in (spec.model_path, *spec.ensemble_paths)
        ]
        return RandomisedNarxBackend(
            members,
            spec.randomise_delay_steps,
            spec.randomise_gain,
            np.random.default_rng(spec.randomisation_seed),
        )
    if spec.backend == "plant":
        plant = plant or build_plant(plant_config_from_dict(spec.twin_config, source="twin config"))
        delay = 1 if spec.action_delay_steps is None else spec.action_delay_steps
        safe = safe_plant(plant, SafetyConfig(max_step_mm=spec.safety_max_step_mm))
        return PlantBackend(safe, invalid_mode=spec.invalid_mode, action_delay_steps=delay)
    raise ValueError(f"backend must be 'model' or 'plant'. Got {spec.backend!r}")


def target_points(backend: Backend, spec: RunSpec) -> tuple[np.ndarray, np.ndarray]:
    """Commands of the grid and the positions the backend settles at (measured now)."""
    return grid_points(backend, spec.grid, spec.grid_extent)


@dataclass
class Assembled:
    env: gym.Env
    backend: Backend
    evaluator: object
    description: dict
    reward_weights: np.ndarray
    """The reward's weights, one per goal coordinate (from ``RunSpec.reward_axes``)."""


def assemble(spec: RunSpec, plant=None) -> Assembled:
    """Backend, task, the (Monitor-wrapped) env and its evaluator for ``spec``; the task's
    goals are the tip's coordinates (``points_mm``, ``evaluation_goals_mm``, ``neutral_mm`` of
    the description too)."""
    backend = make_backend(spec, plant)
    spec.check_widths(backend.channels)
    fixed = backend.nominal  # targets, goals and evaluations: the same every time
    weights = reward_weights(spec.reward_axes, backend.channels)
    kwargs = {"motion_penalty": spec.motion_penalty, "action_penalty": spec.action_penalty}
    if spec.joint_motion_penalty:
        kwargs["joint_motion_penalty"] = spec.joint_motion_penalty
    description: dict = {"workspace_mm": backend.workspace.bounds_mm.tolist()}
    if isinstance(backend, PlantBackend):
        description["safety"] = backend.plant.description()
    if spec.task == "local":
        goal = np.asarray(
            spec.goal_mm
            if spec.goal_mm is not None
            else tip_of(fixed, settled_position(fixed, default_local_command(fixed))),
            dtype=float,
        )
        task = LocalTask(goal, reward_weights=weights)
        evaluator = goal_evaluator(fixed, goal, weights)
        description["goal_mm"] = goal.tolist()
    else:
        commands, settled = target_points(fixed, spec)
        positions = tip_of(fixed, settled)
        goals = evaluation_goals(positions)
        neutral = tip_of(fixed, settled_position(fixed, neutral_command(fixed)))
        description.update(
            points_commands_mm=commands.tolist(),
            points_mm=positions.tolist(),
            evaluation_goals_mm=goals.tolist(),
            neutral_mm=neutral.tolist(),
        )
        if spec.task == "global":
            task = GlobalTask(commands, positions, reward_weights=weights)
            kind = spec.evaluation_reference or thesis_reference(spec.backend)
            evaluator = reference_evaluator(fixed, global_reference(kind, goals, neutral), weights)
            description["evaluation_reference"] = kind
        elif spec.task == "track":
            reference = skew_sine_reference(goals, neutral)
            task = TrackTask(reference, reward_weights=weights)
            evaluator = reference_evaluator(fixed, reference, weights)
        else:
            raise ValueError(f"task must be 'local', 'global' or 'track'. Got {spec.task!r}")
    env = gym.make(ENV_ID, backend=backend, task=task, **kwargs)  # truncated at task.episode_steps
    return Assembled(Monitor(env), backend, evaluator, description, weights)
