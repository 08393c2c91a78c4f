"""Derivatives of the NARX errors for Levenberg–Marquardt (thesis §3.3.5): the one-step
(series-parallel) Jacobian and the free-run (closed-loop) Jacobian, each accumulated into the
normal equations JᵀJ, Jᵀe, and the free run itself in normalised units.

The Jacobian of the free run is computed forward in time (real-time recurrent learning: the
sensitivities ∂ŷ_t/∂θ are propagated through the feedback delays), which is forward-mode
differentiation through time done by hand; it agrees with ``torch.func.jacfwd`` (tested) and
is faster here (``benchmarks/narx_fit.py``). JᵀJ is accumulated in chunks, so memory stays
~50 MB whatever the run length. :mod:`tdcr.sysid.train` runs the two stages on them.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas

from tdcr.errors import TdcrError
from tdcr.sysid.network import NarxStructure, NarxWeights

CHUNK = 2000
"""Samples per block of Jacobian rows when accumulating JᵀJ."""


class TrainingError(TdcrError):
    """Training cannot proceed (non-finite errors, a diverging free run, too little data)."""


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


def free_run_sse(weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> float:
    """Sum of squared normalised free-run errors over a block (inf if it diverges)."""
    errors = free_run(weights, structure, u, y) - y[structure.max_delay :]
    value = float(np.sum(errors**2))
    return value if np.isfinite(value) else float("inf")
