"""Assemble backend, task, environment and evaluator for a training or evaluation run."""

from __future__ import annotations

import json
from dataclasses import MISSING, Field, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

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
from tdcr.envs.registration import DEFAULT_LOCAL_COMMAND_MM, grid_points, reward_weights, settled_position
from tdcr.errors import TdcrError
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS
from tdcr.plant.config import TwinConfig
from tdcr.plant.factory import build_plant, plant_config_from_dict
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
    goal_mm: tuple[float, float, float] | None = None
    """Local goal; default: the backend's settled position at ``DEFAULT_LOCAL_COMMAND_MM``."""
    grid: int = GRID_POINTS
    """Global/track: points per axis of the command grid whose settled positions are the targets."""
    grid_extent: float = GRID_EXTENT
    """Fraction of the tendon limit the grid spans: by default the experts' grid (one
    definition, :data:`tdcr.experts.points.GRID_EXTENT`)."""
    evaluation_reference: Reference | None = None
    """Global task: the reference its evaluations follow (``step`` or ``skew``); None: the
    thesis's, step on the model (§3.5.2) and skew-sine on the plant (§3.5.4)."""
    reward_axes: str = "xyz"
    """Axes rewarded (the global plant policy of the thesis: ``xz``)."""
    invalid_mode: Literal["extrapolate", "valid_only"] = "extrapolate"
    action_delay_steps: int | None = None
    """None: 1 on the plant (the thesis's synchronisation), 0 on the model."""
    motion_penalty: float = 0.0
    action_penalty: float = 0.0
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
        reward_weights(self.reward_axes)
        if self.backend == "plant":
            plant_config_from_dict(self.twin_config, source="RunSpec.twin_config")
        object.__setattr__(self, "ensemble_paths", tuple(self.ensemble_paths))
        if self.goal_mm is not None:
            goal = np.asarray(self.goal_mm, dtype=float)
            if goal.shape != (3,) or not np.all(np.isfinite(goal)):
                raise TdcrError(f"RunSpec.goal_mm must be 3 finite numbers (mm). Got {self.goal_mm!r}")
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
            "safety_max_step_mm": (self.safety_max_step_mm, lambda v: v > 0, "> 0"),
        }
        for name, (value, holds, what) in ranges.items():
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and np.isfinite(value) and holds(value)):
                raise TdcrError(f"RunSpec.{name} must be a finite number {what}. Got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def reward_weights(self) -> np.ndarray:
        return reward_weights(self.reward_axes)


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
    """The dynamics for ``spec`` (a given ``plant`` is shared, as a bench would be)."""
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


def assemble(spec: RunSpec, plant=None) -> Assembled:
    """Backend, task, the (Monitor-wrapped) env and its evaluator for ``spec``."""
    backend = make_backend(spec, plant)
    fixed = backend.nominal  # targets, goals and evaluations: the same every time
    weights = spec.reward_weights
    kwargs = {"motion_penalty": spec.motion_penalty, "action_penalty": spec.action_penalty}
    description: dict = {"workspace_mm": backend.workspace.bounds_mm.tolist()}
    if isinstance(backend, PlantBackend):
        description["safety"] = backend.plant.description()
    if spec.task == "local":
        goal = np.asarray(
            spec.goal_mm if spec.goal_mm is not None else settled_position(fixed, DEFAULT_LOCAL_COMMAND_MM),
            dtype=float,
        )
        task = LocalTask(goal, reward_weights=weights)
        evaluator = goal_evaluator(fixed, goal, weights)
        description["goal_mm"] = goal.tolist()
    else:
        commands, positions = target_points(fixed, spec)
        goals = evaluation_goals(positions)
        neutral = settled_position(fixed, (0.0, 0.0))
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
    return Assembled(Monitor(env), backend, evaluator, description)
