"""Expert trajectories by optimisation through the NARX model (thesis §3.4.1, SPEC §3).

Target points are the model's steady states (every output) for a grid of constant commands
(one axis per motor). For every ordered pair of points (start → goal, start = goal
included) ``per_pair`` trajectories of ``horizon`` steps are found by minimising, in
normalised coordinates of the goal's outputs x (the tip's: the model's ``goal_width``
leading outputs),

    L(τ_i) = Σ_t ‖x_t − x_d‖ − min(e_τ1, …, e_τ(i−1), α),   e_τj = Σ_t ‖x_t − x_j,t‖,

where the τ_j are the pair's earlier trajectories (the second term pushes each new one away
from them, up to α). The inputs are bounded to ±limit. Gradients come from PyTorch autodiff
through the free-running NARX; SciPy's L-BFGS-B handles the bounds. All pairs are solved
together as one batch (their costs are independent, so the batch optimum is each pair's
optimum), one round per trajectory index. ``max_iterations`` caps the optimiser on purpose:
the thesis found that more iterations let it exploit ill-defined regions of the model.
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import minimize

from tdcr.errors import TdcrError, check_field_types, refuse_unknown_keys
from tdcr.experts.points import GRID_EXTENT, GRID_POINTS, command_grid
from tdcr.io import check_finite_arrays, read_npz, write_bytes_atomic
from tdcr.plant.config import TRACKER_RATE_HZ
from tdcr.sysid.narx import (
    DelayLine,
    NarxModel,
    full_layout_weights,
    model_workspace,
    settled_history,
)

EXPERTS_FORMAT = "tdcr-experts"
SMOOTHING = 1e-6
"""‖v‖ is taken as sqrt(‖v‖² + ε²) − ε: differentiable at 0 (identical trajectories)."""


@dataclass(frozen=True)
class ExpertConfig:
    """Knobs of expert generation (defaults: the thesis's)."""

    grid: int = GRID_POINTS
    """Points per motor of the command grid (the endoscope's 3 × 3 = 9 points)."""
    extent: float = GRID_EXTENT
    """Fraction of the tendon limit the grid spans (the thesis kept away from the edge)."""
    horizon: int = 40
    """Steps per trajectory (40 = 1 s)."""
    per_pair: int = 3
    """Trajectories per ordered pair of points."""
    alpha: float = 1.0
    """Cap of the diversity bonus, normalised units (0 removes it)."""
    max_iterations: int = 60
    """L-BFGS-B iteration cap per round (deliberately small)."""
    settle_s: float = 3.0
    """Time the model holds a point's command before a trajectory starts from it."""
    seed: int = 0
    """Seed of the initial guesses of later rounds."""

    def __post_init__(self) -> None:
        if self.grid < 1 or self.horizon < 1 or self.per_pair < 1 or self.max_iterations < 1:
            raise ValueError("grid, horizon, per_pair and max_iterations must be >= 1")
        if not 0 < self.extent <= 1 or self.alpha < 0:
            raise ValueError("extent must lie in (0, 1] and alpha be >= 0")


def grid_commands(config: ExpertConfig, limit_mm: float, n_commands: int) -> np.ndarray:
    """The grid of constant commands of ``config`` for ``n_commands`` motors (:func:`command_grid`)."""
    return command_grid(config.grid, config.extent, limit_mm, n_commands)


def steady_points(model: NarxModel, commands_mm: np.ndarray, settle_steps: int) -> np.ndarray:
    """The model's settled outputs (every one, the tip's first) for each command (mm)."""
    return np.array([settled_history(model, command, settle_steps)[1][-1] for command in commands_mm])


class TorchNarx:
    """The NARX free run in PyTorch (float64), batched, differentiable in the inputs."""

    def __init__(self, model: NarxModel) -> None:
        self.model = model
        self.depth = model.structure.max_delay
        self.inputs, self.outputs = model.structure.n_inputs, model.structure.n_outputs
        self.n_u = self.inputs * self.depth
        as_tensor = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
        self.w1 = as_tensor(full_layout_weights(model))
        self.b1, self.w2, self.b2 = (
            as_tensor(model.weights.b1),
            as_tensor(model.weights.w2),
            as_tensor(model.weights.b2),
        )
        norm = model.normaliser
        self.u_min, self.u_span = as_tensor(norm.u_min), as_tensor(norm.u_max - norm.u_min)
        self.y_min, self.y_span = as_tensor(norm.y_min), as_tensor(norm.y_max - norm.y_min)

    def initial_lines(self, histories: list[tuple[np.ndarray, np.ndarray]]) -> torch.Tensor:
        """Delay lines (B, (n_u + n_y)·D) for settled histories, the same layout the NumPy simulators use."""
        line = DelayLine(self.model, len(histories))
        line.seed(np.array([h[0] for h in histories]), np.array([h[1] for h in histories]), slice(None))
        return torch.as_tensor(line.line.T.copy())

    def step(self, lines: torch.Tensor, input_mm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: delay lines (B, (n_u + n_y)·D) and inputs (B, n_u) mm → the next lines and
        outputs (B, n_y) mm."""
        n_u = self.n_u
        u = (input_mm - self.u_min) / self.u_span
        u_line = torch.cat([u, lines[:, : n_u - self.inputs]], dim=1)
        hidden = torch.relu(torch.cat([u_line, lines[:, n_u:]], dim=1) @ self.w1.T + self.b1)
        y = hidden @ self.w2.T + self.b2
        lines = torch.cat([u_line, y, lines[:, n_u : -self.outputs]], dim=1)
        return lines, self.y_min + y * self.y_span

    def run(self, lines: torch.Tensor, inputs_mm: torch.Tensor) -> torch.Tensor:
        """Outputs (B, H, n_y) mm for inputs (B, H, n_u) mm from delay lines (B, (n_u + n_y)·D)."""
        positions = []
        for t in range(inputs_mm.shape[1]):
            lines, position = self.step(lines, inputs_mm[:, t])
            positions.append(position)
        return torch.stack(positions, dim=1)


def smooth_norm(v: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((v**2).sum(-1) + SMOOTHING**2) - SMOOTHING


@dataclass
class ExpertSet:
    """All expert trajectories and where they come from."""

    points_commands_mm: np.ndarray
    points_mm: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    round: np.ndarray
    inputs_mm: np.ndarray
    positions_mm: np.ndarray
    tracking_cost: np.ndarray
    diversity: np.ndarray
    config: ExpertConfig
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.start)

    def save(self, path: Path) -> None:
        """NumPy ``.npz`` (no pickle) with a JSON string of config and metadata."""
        buffer = io.BytesIO()
        arrays = {
            name: getattr(self, name)
            for name in (
                "points_commands_mm",
                "points_mm",
                "start",
                "goal",
                "round",
                "inputs_mm",
                "positions_mm",
                "tracking_cost",
                "diversity",
            )
        }
        meta = {"format": EXPERTS_FORMAT, "config": asdict(self.config), "metadata": self.metadata}
        np.savez(buffer, **arrays, meta=np.array(json.dumps(meta)))
        write_bytes_atomic(Path(path), buffer.getvalue())

    @classmethod
    def load(cls, path: Path) -> ExpertSet:
        """Read an experts file; errors name the file and what is wrong with it."""
        arrays, meta = read_npz(path, EXPERT_ARRAYS, "experts file", "re-run `tdcr experts`")
        if meta.get("format") != EXPERTS_FORMAT:
            raise TdcrError(f"{path}: not a {EXPERTS_FORMAT} file (run `tdcr experts`)")
        check_finite_arrays(path, arrays)
        _check_expert_shapes(path, arrays)
        metadata = meta.get("metadata")
        if not isinstance(meta.get("config"), dict) or not isinstance(metadata, dict):
            raise TdcrError(
                f"{path}: metadata needs the objects 'config' and 'metadata'; re-run `tdcr experts`"
            )
        refuse_unknown_keys(
            meta["config"], [f.name for f in fields(ExpertConfig)], f"{path}: config has unknown keys"
        )
        try:
            config = ExpertConfig(**meta["config"])
            check_field_types(config, "config.")
        except (TypeError, ValueError) as error:
            raise TdcrError(f"{path}: bad config ({error}); re-run `tdcr experts`") from None
        return cls(**arrays, config=config, metadata=metadata)


def goal_points(experts: ExpertSet, model: NarxModel) -> np.ndarray:
    """The target points' goal coordinates (n, goal_width): the tip's, on ``model``."""
    return experts.points_mm[:, : model.channels.goal_width]


EXPERT_ARRAYS = tuple(f.name for f in fields(ExpertSet) if f.name not in ("config", "metadata"))
"""The arrays of an experts file."""


def _check_expert_shapes(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Refuse arrays that do not fit together: one row per trajectory, grid points and
    trajectories of the same widths, start and goal indices of grid points."""
    points, commands = arrays["points_mm"], arrays["points_commands_mm"]
    inputs, positions, start = arrays["inputs_mm"], arrays["positions_mm"], arrays["start"]
    n = len(start) if start.ndim == 1 else -1
    problems = [
        name
        for name in ("start", "goal", "round", "tracking_cost", "diversity")
        if arrays[name].shape != (n,)
    ]
    if inputs.ndim != 3 or len(inputs) != n or commands.ndim != 2 or inputs.shape[2] != commands.shape[1]:
        problems.append("inputs_mm")
    if (
        positions.ndim != 3
        or len(positions) != n
        or points.ndim != 2
        or positions.shape[2] != points.shape[1]
    ):
        problems.append("positions_mm")
    if len(points) != len(commands):
        problems.append("points_mm")
    if n == 0 or len(points) == 0:
        problems.append("start")
    if problems:
        shapes = {name: list(arrays[name].shape) for name in problems}
        raise TdcrError(f"{path}: arrays of mismatched shapes {shapes}; re-run `tdcr experts`")
    for name in ("start", "goal"):
        index = arrays[name]
        if index.dtype.kind not in "iu" or np.any(index < 0) or np.any(index >= len(points)):
            raise TdcrError(f"{path}: {name} must be indices of the {len(points)} grid points")


def optimise_round(
    narx: TorchNarx,
    lines: torch.Tensor,
    goals: torch.Tensor,
    earlier: torch.Tensor | None,
    initial_mm: np.ndarray,
    limit_mm: float,
    workspace,
    alpha: float,
    max_iterations: int,
):
    """One batch of trajectories to ``goals`` (B, goal_width): minimise the summed pair costs
    with L-BFGS-B; tracking and diversity in the goal's (the tip's) coordinates."""
    batch, horizon = initial_mm.shape[:2]
    width = goals.shape[-1]
    low = torch.as_tensor(workspace.low_mm[:width])
    span = torch.as_tensor(workspace.span_mm[:width])
    goals_n = (goals - low) / span

    def costs(inputs: torch.Tensor):
        positions = narx.run(lines, inputs)
        normalised = (positions[..., :width] - low) / span
        tracking = smooth_norm(normalised - goals_n[:, None, :]).sum(dim=1)
        if earlier is None or alpha == 0:
            diversity = torch.zeros(batch, dtype=torch.float64)
        else:
            distances = smooth_norm(normalised[:, None] - (earlier[..., :width] - low) / span).sum(
                dim=2
            )  # (B, k)
            diversity = torch.clamp(distances.min(dim=1).values, max=alpha)
        return positions, tracking, diversity

    def objective(flat: np.ndarray):
        inputs = torch.tensor(flat.reshape(batch, horizon, narx.inputs), requires_grad=True)
        _, tracking, diversity = costs(inputs)
        total = (tracking - diversity).sum()
        total.backward()
        return float(total.detach()), inputs.grad.numpy().ravel().astype(float)

    result = minimize(
        objective,
        initial_mm.ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=[(-limit_mm, limit_mm)] * initial_mm.size,
        options={"maxiter": max_iterations},
    )
    best = np.clip(result.x.reshape(batch, horizon, narx.inputs), -limit_mm, limit_mm)
    with torch.no_grad():
        positions, tracking, diversity = costs(torch.as_tensor(best))
    return best, positions.numpy(), tracking.numpy(), diversity.numpy(), int(result.nit)


def generate_experts(
    model: NarxModel, config: ExpertConfig, pairs: list[tuple[int, int]] | None = None
) -> ExpertSet:
    """Target points and ``per_pair`` trajectories for every (or the given) ordered pair."""
    limit = float(np.max(np.abs(np.concatenate([model.normaliser.u_min, model.normaliser.u_max]))))
    settle_steps = round(config.settle_s * TRACKER_RATE_HZ)
    commands = grid_commands(config, limit, model.structure.n_inputs)
    points = steady_points(model, commands, settle_steps)
    n = len(commands)
    pairs = pairs if pairs is not None else [(a, b) for a in range(n) for b in range(n)]
    narx = TorchNarx(model)
    histories = [settled_history(model, commands[a], settle_steps) for a, _ in pairs]
    lines = narx.initial_lines(histories)
    goals = torch.as_tensor(points[[b for _, b in pairs]][:, : model.channels.goal_width])
    workspace = model_workspace(model)
    rng = np.random.default_rng(config.seed)
    goal_commands = commands[[b for _, b in pairs]]
    rounds, iterations = [], []
    started = time.perf_counter()
    earlier = None
    for index in range(config.per_pair):
        initial = np.repeat(goal_commands[:, None, :], config.horizon, axis=1)
        if index > 0:  # later rounds start from a perturbed guess
            initial = initial + rng.uniform(-0.5, 0.5, initial.shape) * limit
        initial = np.clip(initial, -limit, limit)
        result = optimise_round(
            narx, lines, goals, earlier, initial, limit, workspace, config.alpha, config.max_iterations
        )
        rounds.append(result)
        iterations.append(result[4])
        new = torch.as_tensor(result[1])[:, None]
        earlier = new if earlier is None else torch.cat([earlier, new], dim=1)
    seconds = time.perf_counter() - started
    k = len(pairs)
    return ExpertSet(
        points_commands_mm=commands,
        points_mm=points,
        start=np.tile([a for a, _ in pairs], config.per_pair),
        goal=np.tile([b for _, b in pairs], config.per_pair),
        round=np.repeat(np.arange(config.per_pair), k),
        inputs_mm=np.concatenate([r[0] for r in rounds]),
        positions_mm=np.concatenate([r[1] for r in rounds]),
        tracking_cost=np.concatenate([r[2] for r in rounds]),
        diversity=np.concatenate([r[3] for r in rounds]),
        config=config,
        metadata={
            "seconds": seconds,
            "iterations_per_round": iterations,
            "settle_steps": settle_steps,
            "limit_mm": limit,
        },
    )
