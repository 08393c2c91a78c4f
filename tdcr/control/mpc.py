"""Offset-free model-predictive control on the identified NARX model.

At every tracker period (25 ms) the controller reads the reach environment's observation
(10 stacked frames of tracked positions, previous action, goal direction and distance,
:mod:`tdcr.control.frames`, of the model's widths; the plant backend has already replaced
invalid readings by eq. 3.7's extrapolation), and

1. rebuilds the model's delay line from it: the last 10 positions and the commands sent
   between them (with ``action_delay_steps`` = 1, the plant backend's synchronisation, the
   command decided one step earlier is still pending and is sent first);
2. updates a constant *state disturbance* ``d`` from the last one-step prediction error,
   ``d ← d + gain · (x_k − x̂_k|k−1)``, added to every prediction before it is fed back
   (standard offset-free MPC: at a steady state the predictions equal the measurement,
   so a static model bias on the plant does not become a steady-state error);
3. solves, for the next ``horizon`` commands ``u``, the box- and rate-constrained least
   squares (normalised coordinates, like the reward; x̂ the predicted goal coordinates, the
   tip's, of the prediction of every output)

       min Σ_t ‖w ∘ (x̂_t + d − x_goal)/span‖² + move_weight · Σ_t ‖(u_t − u_{t−1})/limit‖²,
       |u_t| ≤ limit,  |u_t − u_{t−1}| ≤ max_step_mm,

   (x_goal the current goal held over the horizon, or with ``goal_extrapolation_steps`` the
   goal carried on at its velocity, :func:`smooth_goal_velocity`),
   by projected Levenberg–Marquardt in the increments δ_t = u_t − u_{t−1}: a box
   ``|δ| ≤ max_step_mm`` (projection = clipping), with ``u_t = clip(u_{t−1} + δ_t, ±limit)``
   applied in sequence, so every iterate meets both constraints by construction;
4. applies the first command and keeps the solution, shifted by one step, as the next
   solve's warm start.

The predictions are the NARX free run of :class:`tdcr.sysid.narx.BatchNarxSimulator` (the
project's one NumPy forward pass). Its Jacobian in the inputs comes from the same batched
run: the free run is piecewise affine in its inputs (ReLU hidden layer, linear output,
linear feedback), so a forward difference is exact wherever no hidden unit changes its
activity within the step (``difference_mm`` = 1e-4 mm), and all n_u·H columns plus the
base run are one batched simulation (0.5 ms for n_u = 2, H = 20 on one core).

A solve is given ``budget_s`` of wall-clock time (``None``: unlimited, deterministic). The
result of an iteration that ends after the budget is not used; if not even the first
iteration ends in time, the warm start's first command is applied and the solve is counted
as an overrun. A numerical failure also falls back to the warm start (counted); nothing
is raised towards the plant. Many environments can be controlled at once
(:meth:`MpcController.act_batch`).

Long module: the four steps above are one controller sharing its delay line, disturbance
estimate and warm start; its configuration and statistics live in :mod:`tdcr.control.config`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from tdcr.control.config import MpcConfig, MpcStats
from tdcr.control.frames import FrameLayout, WidthError, check_workspace, goal_to_mm
from tdcr.plant.coordinates import Workspace
from tdcr.sysid.narx import BatchNarxSimulator, NarxModel, model_workspace

RATE_MARGIN = 1e-6
"""Relative margin kept below the rate limit, so that float32 actions never exceed it."""


def sequence_from_increments(
    previous_mm: np.ndarray, increments_mm: np.ndarray, limit_mm: float, rate_mm: float
):
    """Commands ``u_t = clip(u_{t−1} + clip(δ_t, ±rate), ±limit)`` (B, H, n_u) from ``u_{−1}`` (B, n_u).

    Each command stays within ±limit and moves by at most ``rate`` from the one before
    (clipping towards an interval that holds ``u_{t−1}`` never lengthens the step).
    """
    steps = np.clip(increments_mm, -rate_mm, rate_mm)
    commands = np.empty_like(steps)
    current = np.clip(previous_mm, -limit_mm, limit_mm)
    for t in range(steps.shape[1]):
        current = np.clip(current + steps[:, t], -limit_mm, limit_mm)
        commands[:, t] = current
    return commands


SMOOTH_RELATIVE, SMOOTH_ABSOLUTE_MM = 0.1, 0.01
"""A goal moves smoothly when it moves more than 0.01 mm a step and its last two changes
differ by at most 10 % of the larger + 0.01 mm."""


def smooth_goal_velocity(goals_mm: np.ndarray) -> np.ndarray:
    """The goal's last change (B, goal_width) mm per step, from goals (B, F, goal_width) newest
    first, where it moves smoothly (:data:`SMOOTH_RELATIVE`, :data:`SMOOTH_ABSOLUTE_MM`); 0
    where it jumped, holds (read back from float32 frames, a held goal wanders by ~1e-5 mm: it
    stays exactly held), or fewer than 3 frames are given.
    (On the protocol's skew sine over 100 mm the test fails only in the first ~7 % of a move,
    where the goal barely moves; a jump from a held goal fails it by the whole jump.)"""
    batch, frames, width = goals_mm.shape
    if frames < 3:
        return np.zeros((batch, width))
    last, before = goals_mm[:, 0] - goals_mm[:, 1], goals_mm[:, 1] - goals_mm[:, 2]
    change = np.linalg.norm(last - before, axis=1)
    largest = np.maximum(np.linalg.norm(last, axis=1), np.linalg.norm(before, axis=1))
    moving = np.linalg.norm(last, axis=1) > SMOOTH_ABSOLUTE_MM
    smooth = moving & (change <= SMOOTH_RELATIVE * largest + SMOOTH_ABSOLUTE_MM)
    return np.where(smooth[:, None], last, 0.0)


class MpcController:
    """Receding-horizon control of reach-env observations; see the module docstring.

    Args:
        model: the identified NARX model (the prediction model); its widths are the
            controller's (:attr:`channels`, :attr:`layout`).
        config: :class:`MpcConfig` (its ``tracking_weights`` one per goal coordinate; None:
            resolved from the model's goal, :meth:`MpcConfig.for_channels`).
        workspace: the coordinates the observations are normalised in (default: the model's,
            which is the plant's workspace recorded with the identification run).
        tendon_limit_mm: command bound (default: the model's input range, as the model env).
        clock: time source for the budget (seconds; injectable for tests).
    """

    def __init__(
        self,
        model: NarxModel,
        config: MpcConfig | None = None,
        workspace: Workspace | None = None,
        tendon_limit_mm: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.model = model
        self.channels = model.channels
        """The model's commands and outputs: the widths of the observations it reads."""
        self.layout = FrameLayout.of(self.channels)
        self.config = (config or MpcConfig()).for_channels(self.channels)
        """The settings, the tracking weights resolved for the model's widths."""
        self.workspace = workspace or model_workspace(model)
        check_workspace(self.channels, self.workspace, "MPC")
        goal = self.channels.output_names[: self.layout.goal_width]
        if len(self.config.tracking_weights) != len(goal):
            raise WidthError(
                f"MPC tracking_weights has {len(self.config.tracking_weights)} weights; the model's goal has "
                f"{len(goal)} coordinates ({', '.join(goal)}): give one weight each"
            )
        norm = model.normaliser
        self.limit_mm = float(tendon_limit_mm or np.max(np.abs(np.concatenate([norm.u_min, norm.u_max]))))
        self.rate_mm = min(self.config.max_step_mm, 2 * self.limit_mm) * (1 - RATE_MARGIN)
        self.depth = model.structure.max_delay
        self.clock = clock
        self.stats = MpcStats()
        self._weights = (
            np.asarray(self.config.tracking_weights, dtype=float) / self.workspace.span_mm[: len(goal)]
        )
        self._y_span = norm.y_max - norm.y_min
        self._simulators: dict[int, BatchNarxSimulator] = {}
        self._state: dict[str, np.ndarray] | None = None

    # --- observation → delay line ------------------------------------------------------------
    def frames_needed(self) -> int:
        """Observed frames one solve needs: ``D`` positions and the ``D − 1`` commands sent
        between them, which were decided ``action_delay_steps`` frames earlier."""
        return max(self.depth, self.depth - 1 + self.config.action_delay_steps)

    def parse(self, observations: np.ndarray) -> dict[str, np.ndarray]:
        """Seed commands (B, D−1, n_u), positions (B, D, n_y), oldest first, pending commands
        (B, delay, n_u), the last decided command (B, n_u) (mm) and the goal (B, goal_width) mm."""
        observations = np.asarray(observations, dtype=float)
        layout = self.layout
        if observations.ndim != 2 or observations.shape[1] % layout.size:
            raise ValueError(
                f"observations must be (B, frames × {layout.size}) reach-env observations. "
                f"Got shape {observations.shape}"
            )
        frames = observations.reshape(len(observations), -1, layout.size)  # newest first
        delay = self.config.action_delay_steps
        if frames.shape[1] < self.frames_needed():
            raise ValueError(
                f"the observation stacks {frames.shape[1]} frames; MPC on this model needs "
                f"{self.frames_needed()} (delays {self.depth}, action delay {delay})"
            )
        positions = self.workspace.to_mm(frames[:, : self.depth, layout.positions])[:, ::-1]
        decided = frames[:, :, layout.action] * self.limit_mm  # decided[:, i] = a_{k−1−i}
        # The command sent after reading k−j is a_{k−j−delay}; seeds: j = 1..D−1, oldest first.
        commands = decided[:, delay : delay + self.depth - 1][:, ::-1]
        pending = decided[:, :delay][:, ::-1]
        goals = self._frame_goals(frames[:, : min(3, frames.shape[1])])
        return {
            "commands": commands,
            "positions": positions,
            "pending": pending,
            "previous": decided[:, 0],
            "goal": goals[:, 0],
            "goal_velocity": smooth_goal_velocity(goals),
            "measured": positions[:, -1],
        }

    def _frame_goals(self, frames: np.ndarray) -> np.ndarray:
        """The goal (B, F, goal_width) mm each frame (B, F, size) carries: its tip plus the
        direction times the distance."""
        layout = self.layout
        tip = frames[..., : layout.goal_width]
        return goal_to_mm(self.workspace, tip + frames[..., layout.direction] * frames[..., layout.distance])

    def _target(self, parsed: dict, steps: int) -> np.ndarray:
        """The goal (B, 1, goal_width) held, or with ``goal_extrapolation_steps`` the goal path
        (B, steps, goal_width) over the ``steps`` predicted positions."""
        ahead = self.config.goal_extrapolation_steps
        if not ahead:
            return parsed["goal"][:, None]
        carried = np.minimum(np.arange(1, steps + 1), ahead)[None, :, None]
        return parsed["goal"][:, None] + carried * parsed["goal_velocity"][:, None]

    # --- predictions --------------------------------------------------------------------------
    def _simulator(self, n: int) -> BatchNarxSimulator:
        if n not in self._simulators:
            self._simulators[n] = BatchNarxSimulator(self.model, n)
        return self._simulators[n]

    def predict(self, parsed: dict, disturbance_mm: np.ndarray, commands_mm: np.ndarray) -> np.ndarray:
        """Predicted positions (B, K, delay + H, n_y) mm for K sequences of commands (B, K, H, n_u) mm."""
        batch, k = commands_mm.shape[:2]
        n_u, n_y = self.layout.n_commands, self.layout.n_outputs
        pending = np.broadcast_to(parsed["pending"][:, None], (batch, k, *parsed["pending"].shape[1:]))
        inputs = np.concatenate([pending, commands_mm], axis=2).reshape(batch * k, -1, n_u)
        simulator = self._simulator(batch * k)
        simulator.reset(np.repeat(parsed["commands"], k, axis=0), np.repeat(parsed["positions"], k, axis=0))
        offset = np.repeat(disturbance_mm / self._y_span, k, axis=0)
        positions = np.empty((batch * k, inputs.shape[1], n_y))
        for t in range(inputs.shape[1]):
            positions[:, t] = simulator.step(inputs[:, t], offset)
        return positions.reshape(batch, k, -1, n_y)

    def _residuals(self, positions_mm: np.ndarray, parsed: dict) -> np.ndarray:
        """Weighted tracking residuals (..., goal_width·(delay + H)) of the predicted goal
        coordinates (B, ..., delay + H, n_y) against the target (:meth:`_target`), normalised
        coordinates."""
        width = self.layout.goal_width
        shape = positions_mm[..., :width].shape
        target = self._target(parsed, shape[-2])
        goal = target.reshape(target.shape[0], *([1] * (len(shape) - 3)), *target.shape[1:])
        return ((positions_mm[..., :width] - goal) * self._weights).reshape(*shape[:-2], -1)

    def _costs(self, residuals: np.ndarray, increments_mm: np.ndarray) -> np.ndarray:
        moves = (increments_mm / self.limit_mm).reshape(*increments_mm.shape[:-2], -1)
        return (residuals**2).sum(-1) + self.config.move_weight * (moves**2).sum(-1)

    # --- one solve ------------------------------------------------------------------------------
    def _jacobian(self, parsed, disturbance_mm, commands_mm) -> tuple[np.ndarray, np.ndarray]:
        """Base predictions (B, T, n_y) and ∂(tracking residuals)/∂u (B, goal_width·T, n_u·H) by
        forward differences."""
        batch, horizon = commands_mm.shape[:2]
        n = self.layout.n_commands * horizon
        h = self.config.difference_mm
        perturbed = np.repeat(commands_mm[:, None], n + 1, axis=1)  # (B, 1 + n_u·H, H, n_u)
        flat = perturbed.reshape(batch, n + 1, n)
        flat[:, 1:] += h * np.eye(n)
        positions = self.predict(parsed, disturbance_mm, perturbed)
        residuals = self._residuals(positions, parsed)  # (B, 1 + n_u·H, goal_width·T)
        jacobian = (residuals[:, 1:] - residuals[:, :1]).transpose(0, 2, 1) / h
        return positions[:, 0], jacobian

    def _solve(self, parsed, disturbance_mm, warm_mm, started: float):
        """Projected LM from the (feasible) warm start.

        Returns commands (B, H, n_u), their predictions (B, delay + H, n_y), accepted iterations
        (B,) and whether the first iteration missed the budget (then the commands are the warm start).
        """
        config, batch = self.config, len(warm_mm)
        horizon, n_u = warm_mm.shape[1], self.layout.n_commands
        previous = parsed["previous"]
        # Cumulative-sum map δ → u (per channel) of the linearised sequence.
        lower = np.tril(np.ones((horizon, horizon)))
        cumulative = np.kron(lower, np.eye(n_u))
        commands = warm_mm
        best, iterations = None, np.zeros(batch, dtype=int)
        damping = np.full(batch, config.initial_damping)
        active, stalls = np.ones(batch, dtype=bool), np.zeros(batch, dtype=int)
        move = config.move_weight / self.limit_mm**2
        candidates = np.array([0.01, 1.0, 100.0])
        moved, longest = True, 0.0
        for _ in range(config.iterations):
            begun = self.clock()
            if best is not None and self._late(started, longest):
                break  # the next iteration would not end within the budget
            if moved:  # linearise at the new point (after a round without gain: the same one)
                base, jacobian = self._jacobian(parsed, disturbance_mm, commands)
                increments = np.diff(commands, axis=1, prepend=previous[:, None])
                residuals = self._residuals(base, parsed)
                if best is None:
                    best = (commands.copy(), base.copy(), self._costs(residuals, increments))
                    if self._late(started):
                        return best[0], best[1], iterations, True
                j_delta = jacobian @ cumulative  # (B, goal_width·T, n_u·H)
                normal = j_delta.transpose(0, 2, 1) @ j_delta + move * np.eye(n_u * horizon)
                gradient = j_delta.transpose(0, 2, 1) @ residuals[..., None] + move * increments.reshape(
                    batch, -1, 1
                )
                normal, gradient = self._free_subproblem(normal, gradient, increments.reshape(batch, -1))
            scale = np.trace(normal, axis1=1, axis2=2) / normal.shape[1]
            trials = []
            for factor in candidates:
                shifted = normal + (damping * factor * scale)[:, None, None] * np.eye(normal.shape[1])
                step = np.linalg.solve(shifted, gradient)[..., 0].reshape(batch, horizon, n_u)
                trials.append(
                    sequence_from_increments(previous, increments - step, self.limit_mm, self.rate_mm)
                )
            trial_commands = np.stack(trials, axis=1)  # (B, candidates, H, n_u)
            trial_positions = self.predict(parsed, disturbance_mm, trial_commands)
            trial_increments = np.diff(
                trial_commands, axis=2, prepend=np.repeat(previous[:, None, None], len(candidates), axis=1)
            )
            trial_costs = self._costs(self._residuals(trial_positions, parsed), trial_increments)
            if self._late(started):
                return best[0], best[1], iterations, not np.any(iterations)
            choice = np.argmin(trial_costs, axis=1)
            chosen = trial_costs[np.arange(batch), choice]
            improved = active & np.isfinite(chosen) & (chosen < best[2])
            gain = np.where(improved, (best[2] - chosen) / np.maximum(best[2], 1e-300), 0.0)
            rows = np.nonzero(improved)[0]
            best[0][rows] = trial_commands[rows, choice[rows]]
            best[1][rows] = trial_positions[rows, choice[rows]]
            best[2][rows] = chosen[rows]
            iterations += improved
            damping = np.where(improved, damping * candidates[choice] / 3.0, damping * 100.0)
            stalls = np.where(improved, 0, stalls + 1)
            # Converged: a step that gains almost nothing, or two rounds without any gain.
            active &= ~((improved & (gain < config.tolerance)) | (stalls >= 2))
            commands, moved = best[0].copy(), bool(np.any(improved))
            longest = max(longest, self.clock() - begun)
            if not np.any(active):
                break
        return best[0], best[1], iterations, False

    def _free_subproblem(self, normal: np.ndarray, gradient: np.ndarray, increments: np.ndarray):
        """Fix the increments at their rate bound whose descent direction points outward
        (projected Newton, Bertsekas 1982): their rows and columns of the normal matrix become
        the identity and their gradient 0, so the step leaves them where they are and the
        clipping afterwards does not spoil the step of the others."""
        at_bound = np.abs(increments) >= self.rate_mm * (1 - 1e-9)
        outward = at_bound & (np.sign(increments) * gradient[..., 0] < 0)
        free = (~outward).astype(float)
        normal = (
            normal * free[:, :, None] * free[:, None, :] + np.eye(normal.shape[1]) * (1 - free)[:, None, :]
        )
        return normal, gradient * free[..., None]

    def _late(self, started: float, ahead_s: float = 0.0) -> bool:
        """Is the budget spent (or would it be ``ahead_s`` from now)?"""
        budget = self.config.budget_s
        return budget is not None and self.clock() - started + ahead_s > budget

    def use_model(self, model: NarxModel) -> None:
        """Predict with ``model`` from the next solve on (a refit of the same structure and
        normalisation: adaptive MPC, :mod:`tdcr.control.adaptive`); the warm start and the
        disturbance estimate carry over."""
        same = model.structure == self.model.structure and all(
            np.array_equal(getattr(model.normaliser, name), getattr(self.model.normaliser, name))
            for name in ("u_min", "u_max", "y_min", "y_max")
        )
        if not same:
            raise ValueError("a model MPC switches to must have its model's structure and normalisation")
        self.model = model
        self._simulators = {}

    # --- the policy -----------------------------------------------------------------------------
    @property
    def plan_mm(self) -> np.ndarray | None:
        """The last solve's commands (B, H, n_u) mm, the first of which was applied (None before)."""
        return None if self._state is None else self._state["commands"].copy()

    def reset(self) -> None:
        """Forget the warm start and the disturbance (also done when the observation history breaks)."""
        self._state = None

    def _continuing(self, observations: np.ndarray) -> np.ndarray:
        """Per environment: does this observation continue the last one (frames shifted by one)?"""
        state = self._state
        if state is None or state["observation"].shape != observations.shape:
            return np.zeros(len(observations), dtype=bool)
        frames = observations.reshape(len(observations), -1, self.layout.size)
        before = state["observation"].reshape(len(observations), -1, self.layout.size)
        return np.all(frames[:, 1:] == before[:, :-1], axis=(1, 2))

    def _one_step(self, state: dict, parsed: dict) -> np.ndarray:
        """The last solve's prediction of the positions now measured (B, n_y) mm, for the command
        that really produced it (the pending one, or the action applied, whoever chose it)."""
        before = state["parsed"]
        first = before["pending"][:, 0] if self.config.action_delay_steps else parsed["previous"]
        simulator = self._simulator(len(first))
        simulator.reset(before["commands"], before["positions"])
        return simulator.step(first, state["disturbance"] / self._y_span)

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Actions (B, n_u) in [−1, 1] for observations (B, frames × frame size) of B environments."""
        started, cpu_started = self.clock(), time.thread_time()
        observations = np.asarray(observations, dtype=np.float32)
        parsed = self.parse(observations)
        batch, horizon = len(observations), self.config.horizon
        continuing = self._continuing(observations)
        hold = np.repeat(parsed["previous"][:, None], horizon, axis=1)
        disturbance = np.zeros((batch, self.layout.n_outputs))
        warm = hold
        if np.any(continuing):
            state = self._state
            shifted = np.concatenate([state["commands"][:, 1:], state["commands"][:, -1:]], axis=1)
            warm = np.where(continuing[:, None, None], shifted, hold)
            innovation = parsed["measured"] - self._one_step(state, parsed)
            disturbance = np.where(
                continuing[:, None], state["disturbance"] + self.config.disturbance_gain * innovation, 0.0
            )
        warm = sequence_from_increments(
            parsed["previous"],
            np.diff(warm, axis=1, prepend=parsed["previous"][:, None]),
            self.limit_mm,
            self.rate_mm,
        )
        with np.errstate(all="ignore"):
            try:
                commands, predicted, iterations, overrun = self._solve(parsed, disturbance, warm, started)
                failed = not (np.all(np.isfinite(commands)) and np.all(np.isfinite(predicted)))
            except np.linalg.LinAlgError:
                failed = True
        if failed:
            commands, iterations, overrun = warm, np.zeros(batch, dtype=int), False
            disturbance = np.zeros((batch, self.layout.n_outputs))
        self.stats.failures += int(failed)
        self.stats.overruns += int(overrun)
        self._state = {
            "observation": observations.copy(),
            "parsed": parsed,
            "commands": commands,
            "disturbance": disturbance,
        }
        self.stats.iterations.extend(int(i) for i in iterations)
        self.stats.solve_s.append(self.clock() - started)
        self.stats.cpu_s.append(time.thread_time() - cpu_started)
        return (commands[:, 0] / self.limit_mm).astype(np.float32)

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        """The action (n_u,) in [−1, 1] for one observation: a policy for the evaluation protocol."""
        return self.act_batch(np.asarray(observation)[None])[0]
