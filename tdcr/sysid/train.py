"""Two-stage NARX training (thesis §3.3.5), Levenberg–Marquardt throughout.

Stage 1, series-parallel (one step ahead, measured outputs fed back): LM with Bayesian
regularisation as MATLAB ``trainbr`` (Foresee & Hagan 1997). Minimise F = β·E_D + α·E_W
with steps (βJᵀJ + (μ+α)I) δ = −(βJᵀe + αw); after each accepted step
γ = P − α·tr((βJᵀJ + αI)⁻¹), α = γ/(2E_W), β = (N − γ)/(2E_D). μ ×0.1 on success, ×10 on
failure; stop at μ > μ_max, ‖gradient‖ < min_gradient, or the epoch cap.

Stage 2, closed loop (parallel: the model's own predictions fed back, each block's first
``max_delay`` measured samples seed the delays): plain LM as ``trainlm`` on the training
block, early stopping after ``max_fail`` epochs without validation improvement; the
best-validation weights are kept. The Jacobian of the free run is computed forward in
time (real-time recurrent learning: the sensitivities ∂ŷ_t/∂θ are propagated through the
feedback delays), which is forward-mode differentiation through time done by hand; it
agrees with ``torch.func.jacfwd`` (tested) and is faster here (``benchmarks/narx_fit.py``).
JᵀJ is accumulated in chunks, so memory stays ~50 MB whatever the run length.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg import blas
from tqdm import tqdm

from tdcr.sysid.narx import NarxModel
from tdcr.sysid.network import NarxStructure, NarxWeights, Normaliser, regressor_matrix
from tdcr.sysid.recording import Recording

CHUNK = 2000
"""Samples per block of Jacobian rows when accumulating JᵀJ."""


class TrainingError(ValueError):
    """Training cannot proceed (non-finite errors, a diverging free run, too little data)."""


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
def _parameter_slices(structure: NarxStructure) -> tuple[slice, slice, slice, slice]:
    n_in, hidden, n_out = structure.n_regressors, structure.hidden, structure.n_outputs
    ends = np.cumsum([hidden * n_in, hidden, n_out * hidden, n_out])
    return slice(0, ends[0]), slice(ends[0], ends[1]), slice(ends[1], ends[2]), slice(ends[2], ends[3])


def output_jacobian(weights: NarxWeights, z: np.ndarray, structure: NarxStructure) -> np.ndarray:
    """∂output/∂θ for a batch of regressors: (n, n_outputs, P), with the regressors held fixed."""
    pre = z @ weights.w1.T + weights.b1
    active = pre > 0
    activation = np.where(active, pre, 0.0)
    n, hidden, n_out = len(z), structure.hidden, structure.n_outputs
    gain = weights.w2[None, :, :] * active[:, None, :]  # ∂o_j/∂pre_h, (n, n_out, H)
    jacobian = np.zeros((n, n_out, structure.n_parameters))
    s_w1, s_b1, s_w2, s_b2 = _parameter_slices(structure)
    jacobian[:, :, s_w1] = (gain[:, :, :, None] * z[:, None, None, :]).reshape(n, n_out, -1)
    jacobian[:, :, s_b1] = gain
    for j in range(n_out):
        jacobian[:, j, s_w2.start + j * hidden : s_w2.start + (j + 1) * hidden] = activation
    jacobian[:, :, s_b2] = np.eye(n_out)
    return jacobian


def series_parallel_normal_equations(
    weights: NarxWeights, z: np.ndarray, target: np.ndarray, structure: NarxStructure
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors e = ŷ − y (n, n_outputs), JᵀJ and Jᵀe of the one-step predictor, accumulated in chunks."""
    p = structure.n_parameters
    jtj, jte = np.zeros((p, p)), np.zeros(p)
    errors = weights.forward(z) - target
    for start in range(0, len(z), CHUNK):
        stop = start + CHUNK
        jacobian = output_jacobian(weights, z[start:stop], structure).reshape(-1, p)
        accumulate_normal_equations(jtj, jte, jacobian, errors[start:stop].ravel())
    return errors, symmetrise_upper(jtj), jte


def _feedback_columns(structure: NarxStructure) -> np.ndarray:
    offset = structure.n_inputs * len(structure.input_delays)
    return offset + np.arange(structure.n_outputs * len(structure.feedback_delays))


def free_run(weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Normalised free-run predictions for t = max_delay..L-1, seeded by measured y[:max_delay]."""
    n = structure.max_delay
    predicted = np.array(y, dtype=float)
    u_delays, y_delays = np.array(structure.input_delays), np.array(structure.feedback_delays)
    w1t, w2t = weights.w1.T, weights.w2.T
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(n, len(u)):
            z = np.concatenate([u[t - u_delays].ravel(), predicted[t - y_delays].ravel()])
            predicted[t] = np.maximum(z @ w1t + weights.b1, 0.0) @ w2t + weights.b2
    return predicted[n:]


def accumulate_normal_equations(
    jtj: np.ndarray, jte: np.ndarray, jacobian: np.ndarray, errors: np.ndarray
) -> None:
    """jtj += JᵀJ (BLAS ``syrk``: one triangle, half the flops; symmetrised later), jte += Jᵀe."""
    jtj[:] = blas.dsyrk(1.0, jacobian, beta=1.0, c=jtj, trans=1, lower=0, overwrite_c=1)
    jte += jacobian.T @ errors


def symmetrise_upper(matrix: np.ndarray) -> np.ndarray:
    """Fill the lower triangle of an upper-triangular accumulation."""
    return np.triu(matrix) + np.triu(matrix, 1).T


def free_run_normal_equations(
    weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray, keep_jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Errors, JᵀJ, Jᵀe of the free run, by forward sensitivity propagation through time.

    S_t = ∂ŷ_t/∂θ = D_t + Σ_d (∂ŷ_t/∂ŷ_{t−d}) S_{t−d}, where D_t is the derivative with the
    regressor held fixed and the sum runs over feedback delays that point at predictions
    (seeds are measurements and do not depend on θ). The last ``max_delay`` sensitivities
    live twice in a buffer of length 2·max_delay, so the window the sum needs is always one
    contiguous block (no copies per step).
    """
    depth, p = structure.max_delay, structure.n_parameters
    length, hidden, n_in, n_out = len(u), structure.hidden, structure.n_regressors, structure.n_outputs
    u_delays, y_delays = np.array(structure.input_delays), np.array(structure.feedback_delays)
    w1_feedback = weights.w1[:, _feedback_columns(structure)]  # (H, n_out·n_fb)
    window_rows = depth - y_delays  # window row k holds the sample depth - k steps back
    s_w1, s_b1, s_w2, s_b2 = _parameter_slices(structure)
    predicted = np.array(y, dtype=float)
    history = np.zeros((2 * depth, n_out, p))
    through = np.zeros((n_out, depth, n_out))
    direct = np.zeros((n_out, p))
    direct[:, s_b2] = np.eye(n_out)
    direct_w1 = direct[:, s_w1].reshape(n_out, hidden, n_in)
    if not np.shares_memory(direct_w1, direct):
        raise AssertionError("the W1 block of the direct Jacobian must be a view")
    chunk = np.zeros((CHUNK, n_out, p))
    chunk_errors = np.zeros((CHUNK, n_out))
    jtj, jte = np.zeros((p, p)), np.zeros(p)
    errors = np.zeros((length - depth, n_out))
    jacobian = np.zeros((length - depth, n_out, p)) if keep_jacobian else None
    filled = 0
    for t in range(depth, length):
        z = np.concatenate([u[t - u_delays].ravel(), predicted[t - y_delays].ravel()])
        pre = weights.w1 @ z + weights.b1
        active = pre > 0
        activation = np.where(active, pre, 0.0)
        gain = weights.w2 * active  # ∂ŷ/∂pre, (n_out, H)
        np.multiply(gain[:, :, None], z[None, None, :], out=direct_w1)
        direct[:, s_b1] = gain
        for j in range(n_out):
            direct[j, s_w2.start + j * hidden : s_w2.start + (j + 1) * hidden] = activation
        # Only delays that point at predictions (t - d >= depth) carry sensitivity; the
        # others point at seeds, whose window rows are still zero.
        through[:, window_rows, :] = (gain @ w1_feedback).reshape(n_out, len(y_delays), n_out)
        slot = (t - depth) % depth
        window = history[slot : slot + depth]  # samples t - depth .. t - 1, oldest first
        total = direct + np.tensordot(through, window, axes=([1, 2], [0, 1]))
        history[slot] = total
        history[slot + depth] = total
        predicted[t] = activation @ weights.w2.T + weights.b2
        error = predicted[t] - y[t]
        errors[t - depth] = error
        if jacobian is not None:
            jacobian[t - depth] = total
        chunk[filled], chunk_errors[filled] = total, error
        filled += 1
        if filled == CHUNK or t == length - 1:
            accumulate_normal_equations(
                jtj, jte, chunk[:filled].reshape(-1, p), chunk_errors[:filled].ravel()
            )
            filled = 0
    if not np.all(np.isfinite(errors)):
        raise TrainingError(
            "the free run diverged (non-finite predictions); train stage 1 longer or use more data"
        )
    return errors, symmetrise_upper(jtj), jte, None if jacobian is None else jacobian.reshape(-1, p)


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
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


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
    for epoch in tqdm(range(config.br_epochs), desc="stage 1 (trainbr)", disable=not progress, unit="epoch"):
        started = time.perf_counter()
        current = NarxWeights.from_flat(theta, structure)
        errors, jtj, jte = series_parallel_normal_equations(current, z, target, structure)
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
        gamma = (
            p - alpha * float(np.trace(np.linalg.inv(beta * jtj + alpha * identity)))
            if alpha > 0
            else float(p)
        )
        gamma = min(max(gamma, 0.0), float(p))
        alpha = gamma / (2.0 * e_w) if e_w > 0 else 0.0
        beta = (n_errors - gamma) / (2.0 * e_d) if e_d > 0 else beta
        history.append(EpochRecord(epoch, mu, e_d, alpha, beta, gamma, seconds=time.perf_counter() - started))
    return StageResult(NarxWeights.from_flat(theta, structure), history, stop)


# --- stage 2: closed-loop LM with early stopping ---------------------------------------------------
def free_run_sse(weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> float:
    """Sum of squared normalised free-run errors over a block (inf if it diverges)."""
    errors = free_run(weights, structure, u, y) - y[structure.max_delay :]
    value = float(np.sum(errors**2))
    return value if np.isfinite(value) else float("inf")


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
    blocks = contiguous_blocks(len(commands), config.split)
    shortest = min(s.stop - s.start for s in blocks.values())
    if shortest <= 3 * structure.max_delay:
        raise TrainingError(
            f"the run is too short for delays up to {structure.max_delay}: its smallest block has {shortest} "
            f"samples; record at least {int(10 * structure.max_delay / min(config.split))} samples"
        )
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

    :func:`identify_arrays` on its commands and tip positions, plus what the recording
    knows: its kind, seed and excitation, and the plant's workspace (normalised coordinates).
    """
    positions = recording.positions_mm
    if not np.all(np.isfinite(positions)):
        raise TrainingError("the recording has invalid samples: run `tdcr sysid repair` first")
    rate_hz = recording.metadata.get("rate_hz")
    sample_time_s = 1.0 / float(rate_hz) if rate_hz else None
    model = identify_arrays(recording.commands_mm, positions, config, sample_time_s, progress)
    recording_metadata: dict[str, Any] = {
        "recording": {
            key: recording.metadata.get(key) for key in ("kind", "seed", "excitation", "n_samples")
        },
        "workspace_mm": recording.metadata.get("plant", {}).get("limits", {}).get("workspace_mm"),
    }
    model.metadata = {**model.metadata, **recording_metadata}
    return model
