"""Derivatives of the NARX errors for Levenberg–Marquardt (thesis §3.3.5): the one-step
(series-parallel) and the free-run (closed-loop) normal equations JᵀJ, Jᵀe, and the free
run itself in normalised units.

The one-step Jacobian of sample t is ``W2·diag(m_t) ⊗ [z_t, 1]`` on the hidden layer (m_t the
ReLU mask) and ``[I ⊗ a_tᵀ, I]`` on the output layer, so JᵀJ is assembled from sums with one
term per sample (J has one row per output), never from J itself; the largest sum depends on θ
only through the masks and is updated from epoch to epoch with the units whose masks flipped
(:class:`SeriesParallelNormalEquations`).

The free-run Jacobian is computed forward in time (real-time recurrent learning: the
sensitivities ∂ŷ_t/∂θ are propagated through the feedback delays), which is forward-mode
differentiation through time done by hand; it agrees with ``torch.func.jacfwd`` (tested). The
recurrence and the free run are compiled with Numba (no Python per sample); JᵀJ is
accumulated by BLAS in chunks, each in a second thread while the recurrence fills the next,
so memory stays ~50 MB (two chunks) whatever the run length; hidden units that are never
active in the run are left out (their columns of J are zero). Timings, old vs new:
``benchmarks/narx_fit.py``. :mod:`tdcr.sysid.train` runs the two stages on them.

Long module: the derivatives of one network's errors, the one-step and the free-run kind, with
the compiled kernels they share (the forward pass, the masks, the chunked JᵀJ accumulation).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numba
import numpy as np

from tdcr.errors import TdcrError
from tdcr.sysid.network import NarxStructure, NarxWeights

CHUNK = 1000
"""Samples per block of free-run Jacobian rows (one per output) when accumulating JᵀJ."""
ONE_STEP_CHUNK = 3 * CHUNK
"""Samples per block of the one-step sums (one row per sample): as much memory, fewer calls."""


class TrainingError(TdcrError):
    """Training cannot proceed (non-finite errors, a diverging free run, too little data)."""


def _parameter_slices(structure: NarxStructure) -> tuple[slice, slice, slice, slice]:
    n_in, hidden, n_out = structure.n_regressors, structure.hidden, structure.n_outputs
    ends = np.cumsum([hidden * n_in, hidden, n_out * hidden, n_out])
    return slice(0, ends[0]), slice(ends[0], ends[1]), slice(ends[1], ends[2]), slice(ends[2], ends[3])


class SeriesParallelNormalEquations:
    """Errors, JᵀJ and Jᵀe of the one-step predictor on fixed regressors, epoch after epoch.

    J is the derivative of the outputs with the regressors ``z`` held fixed. With z̃ = [z, 1],
    the ReLU mask m and the activations a, every block of JᵀJ is a sum of one term per sample
    (J has one row per output), scaled by W2:

    - hidden × hidden: ``(W2ᵀW2)[h, h'] · Σ m[h] m[h'] z̃ z̃ᵀ``,
    - hidden × output j: ``W2[j, h] · Σ m[h] z̃ [a, 1]ᵀ``,
    - output j × output j: ``Σ [a, 1][a, 1]ᵀ`` (zero between outputs).

    The first sum, the Gram matrix G of the rows m ⊗ z̃, is nearly all the work and depends
    on θ only through the masks, of which few flip from one epoch to the next once stage 1
    settles. It is kept, and updated per flipped unit h: with δ = m_new − m_old,
    ``Δ(m mᵀ) = δ m_newᵀ + m_old δᵀ``, so unit h's samples add ``(δ_h z̃)ᵀ (m_new ⊗ z̃)`` to
    G's block row h and its transpose with m_old to block column h (recomputed instead when
    a quarter of all (sample, unit) masks flipped). Call with each epoch's weights.
    """

    def __init__(self, z: np.ndarray, target: np.ndarray, structure: NarxStructure) -> None:
        self.structure = structure
        self.z = np.asarray(z, dtype=float)
        self.target = np.asarray(target, dtype=float)
        self._extended = np.hstack([self.z, np.ones((len(self.z), 1))])  # z̃
        self._masks: np.ndarray | None = None
        width = structure.hidden * (structure.n_regressors + 1)
        self._mask_gram = np.zeros((width, width))  # G = Σ (m ⊗ z̃)(m ⊗ z̃)ᵀ

    def _masked(self, masks: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
        """Rows m ⊗ z̃ of the samples ``rows``: (n, hidden · (n_regressors + 1))."""
        extended = self._extended[rows]
        return (masks[rows][:, :, None] * extended[:, None, :]).reshape(len(extended), -1)

    def _update_mask_gram(self, masks: np.ndarray) -> None:
        old = self._masks
        self._masks = masks
        flips = None if old is None else masks != old
        if flips is None or 4 * np.count_nonzero(flips) > flips.size:
            self._mask_gram[:] = 0.0
            for start in range(0, len(masks), ONE_STEP_CHUNK):
                rows = self._masked(masks, slice(start, start + ONE_STEP_CHUNK))
                self._mask_gram += rows.T @ rows  # NumPy runs a.T @ a as one BLAS syrk
            return
        width = self._extended.shape[1]
        for unit in np.flatnonzero(np.any(flips, axis=0)):
            samples = np.flatnonzero(flips[:, unit])
            signed = np.where(masks[samples, unit], 1.0, -1.0)[:, None] * self._extended[samples]
            block = slice(unit * width, (unit + 1) * width)
            self._mask_gram[block, :] += signed.T @ self._masked(masks, samples)
            self._mask_gram[:, block] += (signed.T @ self._masked(old, samples)).T

    def __call__(self, weights: NarxWeights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Errors e = ŷ − y (n, n_outputs), JᵀJ and Jᵀe at ``weights``."""
        structure = self.structure
        hidden, n_in, n_out = structure.hidden, structure.n_regressors, structure.n_outputs
        width = n_in + 1
        pre = self.z @ weights.w1.T + weights.b1
        masks = pre > 0
        activation = np.where(masks, pre, 0.0)
        errors = activation @ weights.w2.T + weights.b2 - self.target
        self._update_mask_gram(masks)
        cross = np.zeros((width, hidden, hidden + 1))  # Σ z̃[i] m[h] [a, 1][k]
        outputs = np.zeros((hidden + 1, hidden + 1))  # Σ [a, 1][a, 1]ᵀ
        hidden_gradient = np.zeros((hidden, width))  # Σ (e W2)[h] m[h] z̃[i]
        output_gradient = np.zeros((n_out, hidden + 1))  # Σ e[j] [a, 1]
        for start in range(0, len(self.z), ONE_STEP_CHUNK):
            rows = slice(start, start + ONE_STEP_CHUNK)
            mask = masks[rows].astype(float)
            extended = self._extended[rows]
            with_one = np.hstack([activation[rows], np.ones((len(mask), 1))])
            cross += (extended.T @ (mask[:, :, None] * with_one[:, None, :]).reshape(len(mask), -1)).reshape(
                cross.shape
            )
            outputs += with_one.T @ with_one
            hidden_gradient += ((errors[rows] @ weights.w2) * mask).T @ extended
            output_gradient += errors[rows].T @ with_one

        # Where the blocks' parameters sit in θ: unit h's [w1[h, :], b1[h]], output j's [w2[j, :], b2[j]].
        s_w1, s_b1, s_w2, s_b2 = _parameter_slices(structure)
        hidden_order = np.empty((hidden, width), dtype=np.intp)
        hidden_order[:, :n_in] = s_w1.start + np.arange(hidden * n_in).reshape(hidden, n_in)
        hidden_order[:, n_in] = s_b1.start + np.arange(hidden)
        output_order = np.empty((n_out, hidden + 1), dtype=np.intp)
        output_order[:, :hidden] = s_w2.start + np.arange(n_out * hidden).reshape(n_out, hidden)
        output_order[:, hidden] = s_b2.start + np.arange(n_out)
        hidden_order, output_order = hidden_order.ravel(), output_order.ravel()
        coupling = np.kron(weights.w2.T @ weights.w2, np.ones((width, width)))  # Σ_j W2[j, h] W2[j, h']
        hidden_outputs = cross.transpose(1, 0, 2)[:, :, None, :] * weights.w2.T[:, None, :, None]

        p, n_hidden = structure.n_parameters, hidden * width
        jtj, jte = np.empty((p, p)), np.empty(p)
        jtj[np.ix_(hidden_order, hidden_order)] = coupling * self._mask_gram
        jtj[np.ix_(hidden_order, output_order)] = hidden_outputs.reshape(n_hidden, -1)
        jtj[np.ix_(output_order, hidden_order)] = hidden_outputs.reshape(n_hidden, -1).T
        jtj[np.ix_(output_order, output_order)] = np.kron(np.eye(n_out), outputs)
        jte[hidden_order] = hidden_gradient.ravel()
        jte[output_order] = output_gradient.ravel()
        return errors, jtj, jte


def series_parallel_normal_equations(
    weights: NarxWeights, z: np.ndarray, target: np.ndarray, structure: NarxStructure
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors e = ŷ − y (n, n_outputs), JᵀJ and Jᵀe of the one-step predictor at ``weights``
    (one epoch of :class:`SeriesParallelNormalEquations`)."""
    return SeriesParallelNormalEquations(z, target, structure)(weights)


def accumulate_normal_equations(
    jtj: np.ndarray, jte: np.ndarray, jacobian: np.ndarray, errors: np.ndarray
) -> None:
    """jtj += JᵀJ (one BLAS ``syrk``: one triangle, half the flops, mirrored), jte += Jᵀe.

    Sensitivities that overflow give inf/NaN entries silently: the LM step they lead to is
    rejected."""
    with np.errstate(over="ignore", invalid="ignore"):
        jtj += jacobian.T @ jacobian  # NumPy runs a.T @ a as one BLAS syrk
        jte += jacobian.T @ errors


@numba.njit(cache=True, nogil=True)
def _regressor(out, u, predicted, u_delays, y_delays, t):
    """z_t = [u[t-d] for d in u_delays] + [predicted[t-d] for d in y_delays], into ``out``."""
    k = 0
    for d in u_delays:
        for c in range(u.shape[1]):
            out[k] = u[t - d, c]
            k += 1
    for d in y_delays:
        for c in range(predicted.shape[1]):
            out[k] = predicted[t - d, c]
            k += 1


@numba.njit(cache=True, nogil=True)
def _free_run_steps(w1, b1, w2, b2, u, predicted, u_delays, y_delays, start, ever_active):
    """predicted[t] for t = start..L-1 from the earlier rows of ``predicted`` (in place);
    ``ever_active[h]`` set where unit h's pre-activation was > 0 at some t."""
    hidden, n_out = w1.shape[0], w2.shape[0]
    z = np.empty(w1.shape[1])
    activation = np.empty(hidden)
    for t in range(start, len(u)):
        _regressor(z, u, predicted, u_delays, y_delays, t)
        for h in range(hidden):
            pre = b1[h]
            for i in range(len(z)):
                pre += w1[h, i] * z[i]
            if pre > 0.0:
                ever_active[h] = True
            activation[h] = 0.0 if pre <= 0.0 else pre  # as np.maximum(pre, 0): NaN stays NaN
        for j in range(n_out):
            out = b2[j]
            for h in range(hidden):
                out += w2[j, h] * activation[h]
            predicted[t, j] = out


@numba.njit(cache=True, nogil=True)
def _sensitivity_steps(
    w1, b1, w2, b2, u_delays, y_delays, u, y, predicted, history, start, stop, rows, errors
):
    """Free run and sensitivities S_t = ∂ŷ_t/∂θ for t = start..stop-1, S_t into rows[t - start].

    ``history[t % depth]`` holds S_t for the last ``depth`` samples (the seeds, t < depth, have
    none: their delays are skipped). ``predicted`` holds the run so far (seeds measured).
    """
    depth = history.shape[0]
    hidden, n_in = w1.shape
    n_out = w2.shape[0]
    n_params = rows.shape[2]
    feedback = n_in - n_out * len(y_delays)  # first feedback column of the regressor
    s_b1 = hidden * n_in
    s_w2 = s_b1 + hidden
    s_b2 = s_w2 + n_out * hidden
    z = np.empty(n_in)
    activation = np.empty(hidden)
    gain = np.empty((n_out, hidden))  # ∂ŷ/∂pre
    through = np.empty((n_out, len(y_delays), n_out))  # ∂ŷ_t/∂ŷ_{t-d}
    slots = np.empty(n_out * len(y_delays), dtype=np.int64)  # the past rows S_{t-d}[c] that count:
    channels = np.empty_like(slots)  # history[slots[s], channels[s]], coefficient
    delays = np.empty_like(slots)  # through[j, delays[s], channels[s]]
    for t in range(start, stop):
        _regressor(z, u, predicted, u_delays, y_delays, t)
        for h in range(hidden):
            pre = b1[h]
            for i in range(n_in):
                pre += w1[h, i] * z[i]
            on = pre > 0.0
            activation[h] = pre if on else 0.0
            for j in range(n_out):
                gain[j, h] = w2[j, h] if on else 0.0
        for j in range(n_out):
            out = b2[j]
            for h in range(hidden):
                out += w2[j, h] * activation[h]
            predicted[t, j] = out
            errors[t - depth, j] = out - y[t, j]
            for k in range(len(y_delays)):
                for c in range(n_out):
                    value = 0.0
                    for h in range(hidden):
                        value += gain[j, h] * w1[h, feedback + k * n_out + c]
                    through[j, k, c] = value
        row = rows[t - start]
        for j in range(n_out):
            # D_t: the derivative with the regressor held fixed.
            for h in range(hidden):
                g = gain[j, h]
                base = h * n_in
                for i in range(n_in):
                    row[j, base + i] = g * z[i]
                row[j, s_b1 + h] = g
            for q in range(s_w2, n_params):
                row[j, q] = 0.0
            for h in range(hidden):
                row[j, s_w2 + j * hidden + h] = activation[h]
            row[j, s_b2 + j] = 1.0
        # + Σ_d (∂ŷ_t/∂ŷ_{t-d}) S_{t-d} over the delays that point at predictions, three
        # past rows per pass over the row (a third of the loads and stores of one at a time).
        sources = 0
        for k in range(len(y_delays)):
            if t - y_delays[k] >= depth:
                for c in range(n_out):
                    slots[sources], channels[sources], delays[sources] = (t - y_delays[k]) % depth, c, k
                    sources += 1
        for j in range(n_out):
            target = row[j]
            s = 0
            while s + 3 <= sources:
                a0 = through[j, delays[s], channels[s]]
                a1 = through[j, delays[s + 1], channels[s + 1]]
                a2 = through[j, delays[s + 2], channels[s + 2]]
                p0 = history[slots[s], channels[s]]
                p1 = history[slots[s + 1], channels[s + 1]]
                p2 = history[slots[s + 2], channels[s + 2]]
                for q in range(n_params):
                    target[q] += a0 * p0[q] + a1 * p1[q] + a2 * p2[q]
                s += 3
            while s < sources:
                a0 = through[j, delays[s], channels[s]]
                p0 = history[slots[s], channels[s]]
                for q in range(n_params):
                    target[q] += a0 * p0[q]
                s += 1
        history[t % depth] = row


def _kernel_arguments(weights: NarxWeights, structure: NarxStructure) -> tuple[np.ndarray, ...]:
    """The compiled kernels' weights (contiguous floats) and delays (int64)."""
    arrays = (weights.w1, weights.b1, weights.w2, weights.b2)
    return (
        *(np.ascontiguousarray(a, dtype=np.float64) for a in arrays),
        np.array(structure.input_delays, dtype=np.int64),
        np.array(structure.feedback_delays, dtype=np.int64),
    )


def _free_run_compiled(
    weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The whole free run (seeds included) and which hidden units were ever active in it."""
    w1, b1, w2, b2, u_delays, y_delays = _kernel_arguments(weights, structure)
    u = np.ascontiguousarray(u, dtype=np.float64)
    predicted = np.array(y, dtype=np.float64, order="C")
    ever_active = np.zeros(structure.hidden, dtype=np.bool_)
    _free_run_steps(w1, b1, w2, b2, u, predicted, u_delays, y_delays, structure.max_delay, ever_active)
    return predicted, ever_active


def free_run(weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Normalised free-run predictions for t = max_delay..L-1, seeded by measured y[:max_delay]."""
    return _free_run_compiled(weights, structure, u, y)[0][structure.max_delay :]


def _unit_parameters(structure: NarxStructure, units: np.ndarray) -> np.ndarray:
    """Indices in θ of the parameters of the hidden ``units`` (w1 rows, b1, w2 columns) and of b2."""
    s_w1, s_b1, s_w2, s_b2 = _parameter_slices(structure)
    n_in, hidden = structure.n_regressors, structure.hidden
    w1 = s_w1.start + units[:, None] * n_in + np.arange(n_in)
    w2 = s_w2.start + np.arange(structure.n_outputs)[:, None] * hidden + units
    return np.concatenate([w1.ravel(), s_b1.start + units, w2.ravel(), np.arange(s_b2.start, s_b2.stop)])


def free_run_normal_equations(
    weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray, keep_jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Errors, JᵀJ, Jᵀe of the free run, by forward sensitivity propagation through time.

    S_t = ∂ŷ_t/∂θ = D_t + Σ_d (∂ŷ_t/∂ŷ_{t−d}) S_{t−d}, where D_t is the derivative with the
    regressor held fixed and the sum runs over feedback delays that point at predictions
    (seeds are measurements and do not depend on θ). The recurrence runs compiled, a chunk of
    samples at a time; each chunk of rows of J is then added to JᵀJ by BLAS.

    A hidden unit that is never active in the run has all-zero columns in J (its w1 row, b1
    and w2 column: zero directly, so zero through the feedback too): the recurrence and JᵀJ
    run on the network without such units (the same free run, bit for bit) and their rows and
    columns of JᵀJ are zero. Trained networks keep a few (4 of 20 in ``benchmarks/narx_fit.py``'s).
    """
    _, ever_active = _free_run_compiled(weights, structure, u, y)
    live = np.flatnonzero(ever_active) if np.any(ever_active) else np.arange(1)
    if len(live) == structure.hidden:
        return _free_run_normal_equations(weights, structure, u, y, keep_jacobian)
    reduced = NarxWeights(weights.w1[live], weights.b1[live], weights.w2[:, live], weights.b2)
    errors, jtj_live, jte_live, jacobian_live = _free_run_normal_equations(
        reduced, replace(structure, hidden=len(live)), u, y, keep_jacobian
    )
    p, kept = structure.n_parameters, _unit_parameters(structure, live)
    jtj, jte = np.zeros((p, p)), np.zeros(p)
    jtj[np.ix_(kept, kept)] = jtj_live
    jte[kept] = jte_live
    jacobian = None
    if jacobian_live is not None:
        jacobian = np.zeros((len(jacobian_live), p))
        jacobian[:, kept] = jacobian_live
    return errors, jtj, jte, jacobian


def _free_run_normal_equations(
    weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray, keep_jacobian: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    depth, p, n_out = structure.max_delay, structure.n_parameters, structure.n_outputs
    kernel_weights = _kernel_arguments(weights, structure)
    u, y = np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)
    predicted = y.copy()
    history = np.zeros((depth, n_out, p))  # S_t at history[t % depth]
    errors = np.zeros((max(len(u) - depth, 0), n_out))
    jacobian = np.empty((len(errors), n_out, p)) if keep_jacobian else None
    buffers = [np.empty((min(CHUNK, len(errors)), n_out, p)) for _ in range(2)] if jacobian is None else []
    jtj, jte = np.zeros((p, p)), np.zeros(p)
    # The compiled recurrence (no GIL) fills chunk k while a second thread adds chunk k - 1 to
    # JᵀJ: both cores busy even with single-threaded BLAS.
    with ThreadPoolExecutor(max_workers=1) as accumulator:
        pending = None
        for k, start in enumerate(range(0, len(errors), CHUNK)):
            stop = min(start + CHUNK, len(errors))
            rows = buffers[k % 2][: stop - start] if jacobian is None else jacobian[start:stop]
            _sensitivity_steps(
                *kernel_weights, u, y, predicted, history, start + depth, stop + depth, rows, errors
            )
            if pending is not None:
                pending.result()
            if not np.all(np.isfinite(errors[start:stop])):
                raise TrainingError(
                    "the free run diverged (non-finite predictions); train stage 1 longer or use more data"
                )
            pending = accumulator.submit(
                accumulate_normal_equations, jtj, jte, rows.reshape(-1, p), errors[start:stop].ravel()
            )
        if pending is not None:
            pending.result()
    return errors, jtj, jte, None if jacobian is None else jacobian.reshape(-1, p)


def free_run_sse(weights: NarxWeights, structure: NarxStructure, u: np.ndarray, y: np.ndarray) -> float:
    """Sum of squared normalised free-run errors over a block (inf if it diverges)."""
    errors = free_run(weights, structure, u, y) - y[structure.max_delay :]
    with np.errstate(over="ignore", invalid="ignore"):
        value = float(np.sum(errors**2))
    return value if np.isfinite(value) else float("inf")
