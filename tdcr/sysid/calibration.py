"""Calibrate the physics twin from a recording: the twin's parameters that replay it best.

The twin is simulated under the recorded commands (from a tension reset, like the run) and
its parameters are chosen to minimise the tip-trajectory error on the valid samples, with the
tendon tensions as a second residual where the recording has them. Each residual block is
divided by its signal's spread (the RMS of its columns' standard deviations) and
by the square root of its sample count, so both weigh as relative errors whatever their units
and lengths.

The search: every free parameter continuous, as the logarithm of its ratio to the starting
config's value, by SciPy's trust-region least squares with a forward-difference Jacobian
whose twin runs go to parallel workers (:mod:`tdcr.executors`). The cost is not convex in the
transport delay (a replay one sample late fits a square wave's edges no better than one three
samples late), so the search starts at the delay, in whole samples near the starting
config's, that replays the run best with the other parameters at their starting values; the
twin interpolates a delay between physics steps, so the fit then refines it continuously.

Uncertainty: a block bootstrap, linearised. The run is cut into contiguous blocks; each draw
resamples blocks with replacement and takes one Gauss-Newton step from the optimum on the
resampled residuals (the optimum of the resampled cost to first order), less the whole run's
own step (zero at a converged optimum).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from tdcr.errors import TdcrError
from tdcr.plant.config import TwinConfig
from tdcr.sysid.replay import with_parameters

FREE_BY_DEFAULT = (
    "transport_delay_s",
    "motor_timeconst_s",
    "youngs_modulus_pa",
    "damping_time_s",
    "tip_mass_kg",
    "tendon_friction_n",
    "pretension_n",
)
"""What a calibration estimates unless told otherwise (the rest stays at the starting config's)."""
FREEABLE = (
    *FREE_BY_DEFAULT,
    "tendon_stiffness_n_m",
    "tendon_damping_n_s_m",
    "creep_stiffness_ratio",
    "creep_timeconst_s",
    "backbone_density_kg_m3",
)
"""Every :class:`TwinConfig` field a calibration can estimate (``--free``)."""
DELAY = "transport_delay_s"
BOUND_FACTOR = 5.0
"""A parameter stays within [start / 5, start × 5]."""
DIVERGED_RESIDUAL = 1e3
"""Residual of every sample of a twin run that diverged (a cost no real fit comes near)."""


@dataclass(frozen=True)
class CalibrationSettings:
    """How a calibration searches; saved with its result."""

    free: tuple[str, ...] = FREE_BY_DEFAULT
    """Parameters to estimate (of :data:`FREEABLE`); the others keep the starting config's value."""
    iterations: int = 15
    """Most twin runs of the least squares' own steps (each accepted one adds a Jacobian)."""
    delay_span: int = 3
    """The search starts at the delay, within this many samples of the starting config's, that
    replays the run best with the other parameters at their starting values."""
    difference_step: float = 0.01
    """Forward-difference step of the Jacobian, in log-ratio (0.01: 1 % of the value)."""
    tension_weight: float = 1.0
    """Weight of the tension residual block relative to the position block (0: positions only)."""
    blocks: int = 20
    """Contiguous blocks the run is cut into for the bootstrap."""
    draws: int = 500
    """Bootstrap draws."""
    seed: int = 0
    """Seed of the bootstrap's generator."""

    def __post_init__(self) -> None:
        unknown = [name for name in self.free if name not in FREEABLE]
        if unknown or not self.free:
            raise TdcrError(
                f"cannot calibrate {unknown or 'nothing'}: choose parameters among {list(FREEABLE)}"
            )
        if len(set(self.free)) != len(self.free):
            raise TdcrError(f"each parameter is calibrated once: {list(self.free)} names one twice")
        if self.delay_span < 0 or self.iterations < 1 or self.blocks < 2 or self.draws < 1:
            raise TdcrError("iterations and draws must be >= 1, blocks >= 2 and delay_span >= 0")
        if not (0 < self.difference_step < 0.5) or self.tension_weight < 0:
            raise TdcrError("difference_step must be in (0, 0.5) and tension_weight >= 0")

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


@dataclass(frozen=True)
class Target:
    """What a twin must replay: a run's commands and the readings taken with them.

    Row ``k`` holds the reading taken before command ``k`` was sent (the recording's
    convention), so a twin run records its reading, then steps with the row's command.
    """

    commands_mm: np.ndarray
    """(T, n_commands)."""
    positions_mm: np.ndarray
    """(T, n_outputs); only ``valid`` rows count."""
    valid: np.ndarray
    tensions_n: np.ndarray | None
    """(T, n_tendons), or ``None`` where the run has no tensions to fit."""
    restarts: tuple[int, ...] = ()
    """Rows where the run started again from a tension reset (a resumed recording)."""

    def __post_init__(self) -> None:
        if not self.valid.any():
            raise TdcrError("the run has no valid position sample to calibrate on")

    def scales(self) -> tuple[float, float]:
        """Spread of the valid positions and of the tensions (their residuals' units): the
        root mean square of each column's standard deviation, so a coordinate's offset (where
        the frame's origin is) does not count."""
        position = _spread(self.positions_mm[self.valid])
        tension = 1.0 if self.tensions_n is None else _spread(self.tensions_n)
        return position, tension


def _spread(columns: np.ndarray) -> float:
    """RMS over columns of their standard deviations; 1 for constant signals (nothing to scale)."""
    return float(np.sqrt(np.mean(np.var(columns, axis=0)))) or 1.0


@dataclass
class Fit:
    """The best parameters and what the bootstrap needs of them."""

    log_ratios: np.ndarray
    """Of the free parameters to the starting config's values (the delay's to the profiled start's)."""
    residuals: np.ndarray
    jacobian: np.ndarray
    evaluations: int
    convergence: dict
    """SciPy's account of the search: ``status``, ``message``, ``nfev``, ``optimality``,
    ``converged`` (a tolerance was met, not the budget)."""

    @property
    def cost(self) -> float:
        return float(self.residuals @ self.residuals)


class Calibration:
    """One calibration of ``start``'s parameters to ``target`` (see the module docstring).

    ``run_many`` runs twin jobs (:func:`simulate_job` dicts) and returns their results in
    order: a :class:`tdcr.executors.WorkerPool`'s ``map``, or a cached wrapper of it.
    ``on_evaluation`` is called with the number of twin runs done so far (a progress bar).
    """

    def __init__(
        self,
        start: TwinConfig,
        target: Target,
        settings: CalibrationSettings,
        run_many: Callable[[list[dict]], list],
        on_evaluation: Callable[[int], None] = lambda count: None,
    ) -> None:
        self.start, self.target, self.settings = start, target, settings
        self.run_many, self.on_evaluation = run_many, on_evaluation
        self.rate_hz = start.control_rate_hz
        self.start_values = np.array([getattr(start, name) for name in settings.free], dtype=float)
        """Where the search starts (the delay moves to the profile's best, :meth:`run`)."""
        if np.any(self.start_values <= 0):
            zero = [n for n, v in zip(settings.free, self.start_values, strict=True) if v <= 0]
            raise TdcrError(
                f"the starting config's {zero} must be > 0 to be calibrated (they are searched as ratios); "
                "give a config with a positive value, or leave them fixed"
            )
        self.position_scale, self.tension_scale = target.scales()
        self.blocks = np.array_split(np.arange(len(target.commands_mm)), settings.blocks)
        self.evaluations = 0

    # --- the model ----------------------------------------------------------------------
    def config_at(self, log_ratios: np.ndarray) -> TwinConfig:
        """The twin config at ``log_ratios`` of the free parameters to :attr:`start_values`."""
        values = self.start_values * np.exp(log_ratios)
        return with_parameters(self.start, dict(zip(self.settings.free, values.tolist(), strict=True)))

    def residuals_of(self, result) -> np.ndarray:
        """The weighted residual vector of one twin run (positions, then tensions); a diverged
        run's is :data:`DIVERGED_RESIDUAL` everywhere."""
        target = self.target
        if result is None:
            return np.full(self.residual_size, DIVERGED_RESIDUAL)
        positions = (result[0] - target.positions_mm)[target.valid] / self.position_scale
        parts = [positions.ravel() / math.sqrt(positions.size)]
        if self.fits_tensions:
            tensions = (result[1] - target.tensions_n) / self.tension_scale
            parts.append(math.sqrt(self.settings.tension_weight / tensions.size) * tensions.ravel())
        return np.concatenate(parts)

    @property
    def fits_tensions(self) -> bool:
        return self.target.tensions_n is not None and self.settings.tension_weight > 0

    @property
    def residual_size(self) -> int:
        target = self.target
        size = int(target.valid.sum()) * target.positions_mm.shape[1]
        return size + (target.tensions_n.size if self.fits_tensions else 0)

    def _block_rows(self) -> list[np.ndarray]:
        """Residual-vector indices of each block's samples."""
        target = self.target
        n_y = target.positions_mm.shape[1]
        valid_rows = np.cumsum(target.valid) - 1  # index among valid samples
        n_position = int(target.valid.sum()) * n_y
        rows = []
        for block in self.blocks:
            kept = block[target.valid[block]]
            index = (valid_rows[kept][:, None] * n_y + np.arange(n_y)).ravel()
            if self.fits_tensions:
                n_t = target.tensions_n.shape[1]
                index = np.concatenate([index, n_position + (block[:, None] * n_t + np.arange(n_t)).ravel()])
            rows.append(index)
        return rows

    def evaluate(self, points: list[np.ndarray]) -> list[np.ndarray]:
        """Residual vectors at several log-ratio points, their twin runs in parallel."""
        jobs = [
            {
                "config": self.config_at(x).to_dict(),
                "commands_mm": self.target.commands_mm,
                "restarts": list(self.target.restarts),
            }
            for x in points
        ]
        results = self.run_many(jobs)
        self.evaluations += len(jobs)
        self.on_evaluation(self.evaluations)
        return [self.residuals_of(result) for result in results]

    # --- the search ---------------------------------------------------------------------
    def profile_delay(self) -> dict[int, float]:
        """Cost of each whole-sample delay within ``delay_span`` of the starting config's, the
        other parameters at their starting values; moves :attr:`start_values`' delay to the best."""
        index = self.settings.free.index(DELAY)
        start = round(self.start.transport_delay_s * self.rate_hz)
        span = self.settings.delay_span
        candidates = [d for d in range(start - span, start + span + 1) if d > 0]
        points = []
        for delay in candidates:
            x = np.zeros(len(self.start_values))
            x[index] = math.log(delay / self.rate_hz / self.start_values[index])
            points.append(x)
        costs = {d: float(r @ r) for d, r in zip(candidates, self.evaluate(points), strict=True)}
        if min(costs.values()) >= self.residual_size * DIVERGED_RESIDUAL**2:
            raise TdcrError(
                "the starting twin diverges on this recording at every delay tried: "
                "check the starting --config (geometry, stiffness, timestep)"
            )
        self.start_values[index] = min(costs, key=costs.get) / self.rate_hz
        return costs

    def fit(self) -> Fit:
        """Least squares over the free parameters, from :attr:`start_values`."""
        cache: dict[bytes, np.ndarray] = {}
        step = self.settings.difference_step
        bound = math.log(BOUND_FACTOR)

        def residual(x: np.ndarray) -> np.ndarray:
            key = np.asarray(x, dtype=float).tobytes()
            if key not in cache:
                cache[key] = self.evaluate([x])[0]
            return cache[key]

        def jacobian(x: np.ndarray) -> np.ndarray:
            base = residual(x)
            shifted = [x + step * np.eye(len(x))[i] for i in range(len(x))]
            columns = self.evaluate(shifted)
            return np.stack([(column - base) / step for column in columns], axis=1)

        start_evaluations = self.evaluations
        solution = least_squares(
            residual,
            np.zeros(len(self.start_values)),
            jac=jacobian,
            bounds=(-bound, bound),
            method="trf",
            max_nfev=self.settings.iterations,
            x_scale=1.0,
        )
        convergence = {
            "status": int(solution.status),
            "message": str(solution.message),
            "nfev": int(solution.nfev),
            "optimality": float(solution.optimality),
            "converged": bool(solution.status > 0),
        }
        return Fit(
            solution.x, residual(solution.x), solution.jac, self.evaluations - start_evaluations, convergence
        )

    # --- uncertainty --------------------------------------------------------------------
    def bootstrap(self, fit: Fit) -> dict[str, np.ndarray]:
        """Draws of every free parameter's value (linearised block bootstrap, module docstring).

        Each draw's Gauss-Newton step is taken relative to the whole run's own step (zero at a
        converged optimum), so the draws centre on the estimate even if the search stopped
        short of the optimum."""
        settings = self.settings
        rng = np.random.default_rng(settings.seed)
        blocks = [(fit.jacobian[rows], fit.residuals[rows]) for rows in self._block_rows()]
        normal = np.stack([j.T @ j for j, _ in blocks])
        gradient = np.stack([j.T @ r for j, r in blocks])
        bound = math.log(BOUND_FACTOR)

        def step(counts: np.ndarray) -> np.ndarray:
            return np.linalg.lstsq(np.tensordot(counts, normal, 1), -(counts @ gradient), rcond=None)[0]

        whole = step(np.ones(len(blocks)))
        draws = np.empty((settings.draws, len(fit.log_ratios)))
        for draw in range(settings.draws):
            counts = np.bincount(rng.integers(0, len(blocks), len(blocks)), minlength=len(blocks))
            x = np.clip(fit.log_ratios + step(counts) - whole, -bound, bound)
            draws[draw] = self.start_values * np.exp(x)
        return dict(zip(settings.free, draws.T, strict=True))

    def run(self) -> tuple[Fit, dict[int, float]]:
        """The fit (after the delay profile, when the delay is free) and the profile's costs."""
        profile = self.profile_delay() if DELAY in self.settings.free else {}
        return self.fit(), profile
