"""Two-stage NARX training (thesis §3.3.5), Levenberg–Marquardt throughout.

Stage 1, series-parallel (one step ahead, measured outputs fed back): LM with Bayesian
regularisation as MATLAB ``trainbr`` (Foresee & Hagan 1997). Minimise F = β·E_D + α·E_W
with steps (βJᵀJ + (μ+α)I) δ = −(βJᵀe + αw); after each accepted step
γ = P − α·tr((βJᵀJ + αI)⁻¹), α = γ/(2E_W), β = (N − γ)/(2E_D). μ ×0.1 on success, ×10 on
failure; stop at μ > μ_max, ‖gradient‖ < min_gradient, or the epoch cap.

Stage 2, closed loop (parallel: the model's own predictions fed back, each block's first
``max_delay`` measured samples seed the delays): plain LM as ``trainlm`` on the training
block, early stopping after ``max_fail`` epochs without validation improvement; the
best-validation weights are kept. The Jacobians and normal equations both stages solve
are in :mod:`tdcr.sysid.jacobians`.

Long module: the two stages are one fit; they share the LM step, its solve, the BLAS thread
limit and the stopping rules, and the fit's config and result.
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg import lapack
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from tdcr.sysid.jacobians import (
    SeriesParallelNormalEquations,
    TrainingError,
    free_run_normal_equations,
    free_run_sse,
)
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser, regressor_matrix
from tdcr.sysid.recording import Recording


@dataclass(frozen=True)
class TrainConfig:
    """Knobs of both stages, with MATLAB's defaults where the thesis used them."""

    structure: NarxStructure = field(default_factory=NarxStructure)
    """Delays and hidden units."""
    seed: int = 0
    """Seed of the initial weights."""
    br_epochs: int = 60
    """Stage 1 epoch cap (MATLAB: 1000; converges well before on 36k samples)."""
    br_mu: float = 0.005
    """Stage 1 initial μ (trainbr)."""
    lm_epochs: int = 40
    """Stage 2 epoch cap."""
    lm_mu: float = 0.001
    """Stage 2 initial μ (trainlm)."""
    mu_decrease: float = 0.1
    mu_increase: float = 10.0
    mu_max: float = 1e10
    min_gradient: float = 1e-7
    max_fail: int = 6
    """Stage 2: epochs without validation improvement before stopping."""
    split: tuple[float, float, float] = (0.70, 0.15, 0.15)
    """Contiguous train / validation / test blocks of the identification run."""
    closed_loop: bool = True
    """Run stage 2 (off: the series-parallel model is the result)."""

    def __post_init__(self) -> None:
        if len(self.split) != 3 or any(f <= 0 for f in self.split) or abs(sum(self.split) - 1) > 1e-9:
            raise ValueError(f"split must be three positive fractions summing to 1. Got {self.split}")
        if self.br_epochs < 0 or self.lm_epochs < 0 or self.max_fail < 1:
            raise ValueError("epoch caps must be >= 0 and max_fail >= 1")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["structure"] = {k: list(v) if isinstance(v, tuple) else v for k, v in data["structure"].items()}
        data["split"] = list(self.split)
        return data


# --- Jacobians ------------------------------------------------------------------------------
# --- stage 1: Bayesian-regularised LM ---------------------------------------------------------
@dataclass
class EpochRecord:
    epoch: int
    mu: float
    error: float
    """Sum of squared (normalised) errors E_D on the stage's training data."""
    alpha: float = 0.0
    beta: float = 1.0
    gamma: float = 0.0
    validation: float | None = None
    seconds: float = 0.0


@dataclass
class StageResult:
    weights: NarxWeights
    history: list[EpochRecord]
    stop_reason: str

    def to_dict(self) -> dict:
        return {
            "stop_reason": self.stop_reason,
            "epochs": len(self.history),
            "history": [asdict(record) for record in self.history],
        }


FIT_BLAS_THREADS: int | None = 1
"""BLAS threads while a stage runs (None: the library's default). One: a stage is many
medium-sized BLAS and LAPACK calls, whose thread hand-offs cost more than they gain on two
cores and collapse when the machine is shared (stage 1 at the thesis's scale, load 5 on 2
cores: 215 s with OpenBLAS's 2 threads, 20 s with 1); the free run's JᵀJ gets a core of its
own alongside the compiled recurrence instead (:func:`free_run_normal_equations`)."""


def _blas_threads(stage):
    """Run ``stage`` with at most :data:`FIT_BLAS_THREADS` BLAS threads."""

    @functools.wraps(stage)
    def limited(*args, **kwargs):
        with threadpool_limits(limits=FIT_BLAS_THREADS, user_api="blas"):
            return stage(*args, **kwargs)

    return limited


def lm_step(
    theta: np.ndarray,
    curvature: np.ndarray,
    descent: np.ndarray,
    objective: float,
    objective_at,
    mu: float,
    config: TrainConfig,
) -> tuple[np.ndarray | None, float, float]:
    """One Levenberg–Marquardt step: solve (curvature + μI)δ = descent, accept if the objective
    falls (then μ ×= decrease), else μ ×= increase and retry. Returns (new θ or None, μ, the
    objective at the new θ); None when μ exceeded ``mu_max``."""
    identity = np.eye(len(theta))
    while True:
        trial = theta + _solve(curvature + mu * identity, descent)
        value = objective_at(trial)
        if np.isfinite(value) and value < objective:
            return trial, mu * config.mu_decrease, value
        mu *= config.mu_increase
        if mu > config.mu_max:
            return None, mu, objective


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the symmetric LM system: Cholesky (half LU's flops), LU where it is not
    numerically positive definite, least squares where it is singular."""
    factor, info = lapack.dpotrf(matrix, lower=0, clean=0)
    if info == 0:
        solution, info = lapack.dpotrs(factor, rhs, lower=0)
        if info == 0:
            return solution
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def _trace_of_inverse(matrix: np.ndarray) -> float:
    """tr(A⁻¹) of a symmetric positive definite A as ‖U⁻¹‖²_F from its Cholesky factor
    A = UᵀU (a third of an explicit inverse's flops); the inverse where that fails."""
    factor, info = lapack.dpotrf(matrix, lower=0, clean=1)
    if info == 0:
        inverse, info = lapack.dtrtri(factor, lower=0)
        if info == 0:
            return float(np.sum(inverse**2))
    return float(np.trace(np.linalg.inv(matrix)))


@_blas_threads
def train_bayesian_lm(
    weights: NarxWeights,
    z: np.ndarray,
    target: np.ndarray,
    structure: NarxStructure,
    config: TrainConfig,
    progress: bool = False,
) -> StageResult:
    """Stage 1 (``trainbr``) on series-parallel regressors ``z`` and normalised targets."""
    theta = weights.flat.copy()
    n_errors, p = target.size, structure.n_parameters
    alpha, beta, mu = 0.0, 1.0, config.br_mu
    history: list[EpochRecord] = []
    stop = "epoch cap"
    identity = np.eye(p)
    normal_equations = SeriesParallelNormalEquations(z, target, structure)
    for epoch in tqdm(range(config.br_epochs), desc="stage 1 (trainbr)", disable=not progress, unit="epoch"):
        started = time.perf_counter()
        errors, jtj, jte = normal_equations(NarxWeights.from_flat(theta, structure))
        e_d, e_w = float(np.sum(errors**2)), float(theta @ theta)
        objective = beta * e_d + alpha * e_w
        gradient = beta * jte + alpha * theta
        if np.linalg.norm(gradient) < config.min_gradient:
            stop = "minimum gradient"
            break

        def objective_at(trial: np.ndarray, beta: float = beta, alpha: float = alpha) -> float:
            errors = NarxWeights.from_flat(trial, structure).forward(z) - target
            return beta * float(np.sum(errors**2)) + alpha * float(trial @ trial)

        accepted, mu, _ = lm_step(
            theta, beta * jtj + alpha * identity, -gradient, objective, objective_at, mu, config
        )
        if accepted is None:
            stop = "maximum mu"
            break
        theta = accepted
        e_d = float(np.sum((NarxWeights.from_flat(theta, structure).forward(z) - target) ** 2))
        e_w = float(theta @ theta)
        # Evidence framework: effective number of parameters, then new α and β.
        gamma = p - alpha * _trace_of_inverse(beta * jtj + alpha * identity) if alpha > 0 else float(p)
        gamma = min(max(gamma, 0.0), float(p))
        alpha = gamma / (2.0 * e_w) if e_w > 0 else 0.0
        beta = (n_errors - gamma) / (2.0 * e_d) if e_d > 0 else beta
        history.append(EpochRecord(epoch, mu, e_d, alpha, beta, gamma, seconds=time.perf_counter() - started))
    return StageResult(NarxWeights.from_flat(theta, structure), history, stop)


# --- stage 2: closed-loop LM with early stopping ---------------------------------------------------
@_blas_threads
def train_closed_loop_lm(
    weights: NarxWeights,
    structure: NarxStructure,
    blocks: dict[str, tuple[np.ndarray, np.ndarray]],
    config: TrainConfig,
    progress: bool = False,
) -> StageResult:
    """Stage 2 (``trainlm``) on the free run of the train block, early stop on validation."""
    theta = weights.flat.copy()
    u_train, y_train = blocks["train"]
    u_val, y_val = blocks["validation"]
    mu = config.lm_mu
    best_theta = theta.copy()
    best_val = free_run_sse(weights, structure, u_val, y_val)
    history: list[EpochRecord] = []
    fails, stop = 0, "epoch cap"
    for epoch in tqdm(
        range(config.lm_epochs), desc="stage 2 (closed loop)", disable=not progress, unit="epoch"
    ):
        started = time.perf_counter()
        errors, jtj, jte, _ = free_run_normal_equations(
            NarxWeights.from_flat(theta, structure), structure, u_train, y_train
        )
        sse = float(np.sum(errors**2))
        if np.linalg.norm(jte) < config.min_gradient:
            stop = "minimum gradient"
            break
        accepted, mu, trial_sse = lm_step(
            theta,
            jtj,
            -jte,
            sse,
            lambda trial: free_run_sse(NarxWeights.from_flat(trial, structure), structure, u_train, y_train),
            mu,
            config,
        )
        if accepted is None:
            stop = "maximum mu"
            break
        theta, sse = accepted, trial_sse
        val = free_run_sse(NarxWeights.from_flat(theta, structure), structure, u_val, y_val)
        history.append(EpochRecord(epoch, mu, sse, validation=val, seconds=time.perf_counter() - started))
        if val < best_val:
            best_val, best_theta, fails = val, theta.copy(), 0
        else:
            fails += 1
            if fails >= config.max_fail:
                stop = f"validation did not improve for {config.max_fail} epochs"
                break
    return StageResult(NarxWeights.from_flat(best_theta, structure), history, stop)


# --- the whole identification ---------------------------------------------------------------------
def contiguous_blocks(length: int, split: tuple[float, float, float]) -> dict[str, slice]:
    """Train / validation / test index ranges, in order, without overlap or shuffling."""
    train_end = round(split[0] * length)
    val_end = train_end + round(split[1] * length)
    return {
        "train": slice(0, train_end),
        "validation": slice(train_end, val_end),
        "test": slice(val_end, length),
    }


BLOCK_DELAYS = 3
"""Each of a run's train / validation / test blocks must hold more than this many times the
longest delay (the seeds of its free run and a free run past them)."""


def smallest_block(length: int, split: tuple[float, float, float]) -> int:
    """Samples in the shortest of a run's train / validation / test blocks."""
    return min(block.stop - block.start for block in contiguous_blocks(length, split).values())


def long_enough(length: int, config: TrainConfig) -> bool:
    """Whether :func:`identify_arrays` takes a run of ``length`` samples with ``config``'s
    delays and split (:data:`BLOCK_DELAYS`)."""
    return smallest_block(length, config.split) > BLOCK_DELAYS * config.structure.max_delay


def shortest_run(config: TrainConfig) -> int:
    """The run length from which :func:`identify_arrays` takes every run with ``config``'s
    delays and split (:func:`long_enough`; delays 1..10 in 70 / 15 / 15 % blocks: 206). The
    blocks' rounding makes some lengths above the first accepted one fail for other splits,
    so this is the floor of the accepted range."""
    # from here on each block holds at least min(split)·length − 1 samples, more than needed
    length = int((BLOCK_DELAYS * config.structure.max_delay + 1) / min(config.split)) + 1
    while length > 1 and long_enough(length - 1, config):
        length -= 1
    return length


def identify_arrays(
    commands: np.ndarray,
    outputs: np.ndarray,
    config: TrainConfig,
    sample_time_s: float | None = None,
    progress: bool = False,
) -> NarxModel:
    """Fit a NARX model (both stages) to any system's gap-free run: the plain-array entry point.

    ``commands`` (T, n_u) and ``outputs`` (T, n_y) in the system's own units, one row per
    sample, oldest first; the widths come from the arrays (``config.structure``'s delays and
    hidden units are kept, its widths replaced). ``sample_time_s`` is recorded in the
    model's metadata. The model's metadata also holds the resolved training config, the
    blocks, both stages' histories and the free-run RMSE per block (output units).
    """
    commands, outputs = np.asarray(commands, dtype=float), np.asarray(outputs, dtype=float)
    if commands.ndim != 2 or outputs.ndim != 2 or len(commands) != len(outputs):
        raise TrainingError(
            f"commands must be (T, n_u) and outputs (T, n_y) with the same T. "
            f"Got {commands.shape} and {outputs.shape}"
        )
    if not (np.all(np.isfinite(commands)) and np.all(np.isfinite(outputs))):
        raise TrainingError("commands and outputs must be finite: repair the gaps first")
    if sample_time_s is not None and not (np.isfinite(sample_time_s) and sample_time_s > 0):
        raise TrainingError(f"sample_time_s must be a positive number of seconds. Got {sample_time_s!r}")
    structure = replace(config.structure, n_inputs=commands.shape[1], n_outputs=outputs.shape[1])
    config = replace(config, structure=structure)
    if not long_enough(len(commands), config):
        raise TrainingError(
            f"the run is too short for delays up to {structure.max_delay}: its smallest block has "
            f"{smallest_block(len(commands), config.split)} samples; "
            f"record at least {shortest_run(config)} samples"
        )
    blocks = contiguous_blocks(len(commands), config.split)
    normaliser = Normaliser.fit(commands[blocks["train"]], outputs[blocks["train"]])
    u, y = normaliser.u(commands), normaliser.y(outputs)
    normalised = {name: (u[s], y[s]) for name, s in blocks.items()}
    started = time.perf_counter()
    initial = NarxWeights.initial(structure, np.random.default_rng(config.seed))
    u_train, y_train = normalised["train"]
    z = regressor_matrix(structure, u_train, y_train)
    stage1 = train_bayesian_lm(initial, z, y_train[structure.max_delay :], structure, config, progress)
    stage1_seconds = time.perf_counter() - started
    weights, stage2 = stage1.weights, None
    if config.closed_loop and config.lm_epochs > 0:
        stage2 = train_closed_loop_lm(weights, structure, normalised, config, progress)
        weights = stage2.weights
    model = NarxModel(structure, normaliser, weights)
    model.metadata = {
        "train_config": config.to_dict(),
        "sample_time_s": sample_time_s,
        "rest_position_mm": outputs[0].tolist(),
        "blocks": {name: [s.start, s.stop] for name, s in blocks.items()},
        "stage1": stage1.to_dict(),
        "stage2": stage2.to_dict() if stage2 else None,
        "seconds": {"stage1": stage1_seconds, "total": time.perf_counter() - started},
        "free_run_rmse_mm": {
            name: block_free_run_rmse(model, commands[s], outputs[s]) for name, s in blocks.items()
        },
    }
    return model


def block_free_run_rmse(model: NarxModel, commands: np.ndarray, outputs: np.ndarray) -> list[float]:
    """RMSE per output channel of the free run over a block, seeded by its first samples."""
    seeds = model.structure.max_delay
    errors = (model.free_run_mm(commands, outputs) - outputs)[seeds:]
    return np.sqrt(np.mean(errors**2, axis=0)).tolist()


def identify(recording: Recording, config: TrainConfig, progress: bool = False) -> NarxModel:
    """Fit a NARX model to a repaired identification run of the plant (both stages).

    :func:`identify_arrays` on its commands and tracked outputs, plus what the recording
    knows: its channels (names, units: the model's widths), kind, seed and excitation, and
    the plant's workspace (normalised coordinates).
    """
    positions = recording.positions_mm
    if not np.all(np.isfinite(positions)):
        raise TrainingError("the recording has invalid samples: run `tdcr sysid repair` first")
    rate_hz = recording.metadata.get("rate_hz")
    sample_time_s = 1.0 / float(rate_hz) if rate_hz else None
    model = identify_arrays(recording.commands_mm, positions, config, sample_time_s, progress)
    recording_metadata: dict[str, Any] = {
        "channels": recording.channels.to_dict(),
        "recording": {
            key: recording.metadata.get(key) for key in ("kind", "seed", "excitation", "n_samples")
        },
        "workspace_mm": recording.metadata.get("plant", {}).get("limits", {}).get("workspace_mm"),
    }
    model.metadata = {**model.metadata, **recording_metadata}
    return model
