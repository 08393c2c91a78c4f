"""Reconstruct invalid tracker samples (thesis §3.3.2, appendix A; SPEC §2 with its erratum).

Offline, a gap of 1–3 invalid samples starting at ``k`` is filled from the
constant-acceleration recurrence (thesis eqs. 3.7, A.1–A.3)

    x[n+1] = x[n] + (x[n] - x[n-1]) + ½ (x[n] - 2 x[n-1] + x[n-2])

written for every missing sample and solved together with the known ``x[k-2]``,
``x[k-1]`` and the first valid sample after the gap; for one missing sample this gives
``x[k] = -1/5 x[k-2] + 4/5 x[k-1] + 2/5 x[k+1]`` (thesis eq. 3.1 is misprinted) and for
two and three the appendix's eqs. A.7–A.8 and A.4–A.6. Longer gaps are filled by the
second-order polynomial through ``x[k-2]``, ``x[k-1]`` and the first valid sample after.

Edges: the run is trimmed to start at the first two consecutive valid samples and to end
at the last valid one (a gap there has no samples on one side to repair from). A run with
more than ``max_invalid_fraction`` invalid samples is refused.

Online (while controlling), :class:`OnlineExtrapolator` predicts an invalid sample from the
last three with the same recurrence, clipped to the workspace.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cache

import numpy as np

from tdcr.errors import TdcrError
from tdcr.sysid.recording import Recording

RECURRENCE = np.array([2.5, -2.0, 0.5])
"""x[n+1] = 2.5 x[n] - 2 x[n-1] + 0.5 x[n-2]."""
LONGEST_RECURRENCE_GAP = 3
"""Gaps up to this length use the recurrence; longer ones the quadratic."""


class RepairError(TdcrError):
    """A run cannot be repaired (too many invalid samples, or nothing valid to anchor on)."""


@cache
def gap_coefficients(length: int) -> np.ndarray:
    """Weights (length × 3) of ``x[k-2], x[k-1], x[k+length]`` for each missing ``x[k+i]``."""
    if length < 1:
        raise ValueError(f"gap length must be >= 1. Got {length}")
    if length > LONGEST_RECURRENCE_GAP:
        return _quadratic_coefficients(length)
    # Unknowns x[k..k+g-1]; one recurrence equation per unknown, predicting x[n+1] from
    # x[n], x[n-1], x[n-2] for n = k..k+g-1. Knowns: a = x[k-2], b = x[k-1], c = x[k+g].
    offsets = {-2: ("known", 0), -1: ("known", 1), length: ("known", 2)}
    unknown = np.zeros((length, length))
    known = np.zeros((length, 3))
    for row, n in enumerate(range(length)):
        for offset, weight in (
            (n + 1, 1.0),
            (n, -RECURRENCE[0]),
            (n - 1, -RECURRENCE[1]),
            (n - 2, -RECURRENCE[2]),
        ):
            if offset in offsets:
                known[row, offsets[offset][1]] += weight
            else:
                unknown[row, offset] += weight
    return np.linalg.solve(unknown, -known)


def _quadratic_coefficients(length: int) -> np.ndarray:
    """Lagrange weights of the quadratic through t = -2, -1, length, evaluated at 0..length-1."""
    nodes = np.array([-2.0, -1.0, float(length)])
    t = np.arange(length, dtype=float)[:, None]
    weights = np.ones((length, 3))
    for j in range(3):
        for m in range(3):
            if m != j:
                weights[:, j] *= ((t - nodes[m]) / (nodes[j] - nodes[m]))[:, 0]
    return weights


def find_gaps(known: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of every run of False in ``known``."""
    padded = np.concatenate([[True], known.astype(bool), [True]])
    changes = np.diff(padded.astype(int))
    starts = np.nonzero(changes == -1)[0]
    ends = np.nonzero(changes == 1)[0]
    return [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]


@dataclass
class RepairResult:
    """Filled positions, which samples were filled, and what was trimmed."""

    positions_mm: np.ndarray
    repaired: np.ndarray
    start: int
    """Index of the first kept sample of the original run."""
    stop: int
    """One past the last kept sample of the original run."""
    gap_counts: dict[str, int]

    def summary(self) -> dict:
        return {
            "trimmed_start": self.start,
            "trimmed_end_at": self.stop,
            "n_repaired": int(self.repaired.sum()),
            "gap_counts": self.gap_counts,
        }


def repair_positions(
    positions_mm: np.ndarray, known: np.ndarray, max_invalid_fraction: float = 0.5
) -> RepairResult:
    """Trim the edges and fill every interior gap (see module docstring)."""
    known = np.asarray(known, dtype=bool)
    if np.ndim(positions_mm) != 2 or len(positions_mm) != len(known):
        raise ValueError(
            f"positions must have shape (T, n_outputs) matching the flags. Got {np.shape(positions_mm)}"
        )
    invalid_fraction = 1.0 - known.mean() if len(known) else 1.0
    if invalid_fraction > max_invalid_fraction:
        raise RepairError(
            f"{100 * invalid_fraction:.1f} % of the samples are invalid "
            f"(limit {100 * max_invalid_fraction:.0f} %); the run cannot be repaired: "
            "check the tracker and record again"
        )
    pairs = np.nonzero(known[:-1] & known[1:])[0]
    if pairs.size == 0:
        raise RepairError("no two consecutive valid samples: nothing to anchor a repair on")
    start, stop = int(pairs[0]), int(np.nonzero(known)[0][-1]) + 1
    filled = np.array(positions_mm[start:stop], dtype=float)
    kept = known[start:stop]
    repaired = np.zeros(len(kept), dtype=bool)
    counts = {"1": 0, "2": 0, "3": 0, ">3": 0}
    for gap_start, length in find_gaps(kept):
        anchors = filled[[gap_start - 2, gap_start - 1, gap_start + length]]
        filled[gap_start : gap_start + length] = gap_coefficients(length) @ anchors
        repaired[gap_start : gap_start + length] = True
        counts[str(length) if length <= LONGEST_RECURRENCE_GAP else ">3"] += 1
    return RepairResult(filled, repaired, start, stop, counts)


def repair_recording(recording: Recording, max_invalid_fraction: float = 0.5) -> Recording:
    """A copy of ``recording`` trimmed and with every gap filled (flagged ``repaired``); a
    recording with a non-finite time, command or tension value is refused."""
    recording.check_signals()
    result = repair_positions(recording.positions_mm, recording.known, max_invalid_fraction)
    keep = slice(result.start, result.stop)
    trimmed = {
        f.name: getattr(recording, f.name)[keep]
        for f in dataclasses.fields(Recording)
        if f.name != "metadata"
    }
    trimmed["positions_mm"] = result.positions_mm
    trimmed["repaired"] = recording.repaired[keep] | result.repaired
    metadata = {**recording.metadata, "repair": result.summary()}
    return Recording(**trimmed, metadata=metadata)


class OnlineExtrapolator:
    """Stand-in positions for invalid readings while controlling (thesis eq. 3.7).

    Feed every reading's position (or ``None``); get back a position: the measured one,
    or the recurrence's prediction from the last three returned positions, clipped to the
    workspace ``bounds_mm`` (n_outputs × 2: min, max per coordinate). Until three positions are known, an
    invalid reading repeats the last one; before any position it is an error.
    """

    def __init__(self, bounds_mm: np.ndarray) -> None:
        self.bounds_mm = np.asarray(bounds_mm, dtype=float)
        shaped = self.bounds_mm.ndim == 2 and self.bounds_mm.shape[1] == 2
        if not shaped or np.any(self.bounds_mm[:, 0] > self.bounds_mm[:, 1]):
            raise ValueError(
                f"bounds_mm must be rows of (min, max), one per coordinate. Got {self.bounds_mm.tolist()}"
            )
        self.history: list[np.ndarray] = []
        self.extrapolated_count = 0

    def reset(self) -> None:
        self.history = []

    def update(self, position_mm: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """The position to use and whether it was extrapolated."""
        extrapolated = position_mm is None
        if extrapolated:
            if not self.history:
                raise RepairError("the first reading is invalid: no position to extrapolate from")
            if len(self.history) < 3:
                position_mm = self.history[-1]
            else:
                position_mm = extrapolate(np.array(self.history[-3:]), self.bounds_mm)
            self.extrapolated_count += 1
        position_mm = np.asarray(position_mm, dtype=float)
        self.history = [*self.history[-2:], position_mm]
        return position_mm, extrapolated


def extrapolate(last_three_mm: np.ndarray, bounds_mm: np.ndarray) -> np.ndarray:
    """Eq. 3.7 from ``[x[k-2], x[k-1], x[k]]`` (3 × n_outputs), clipped to ``bounds_mm``."""
    x_km2, x_km1, x_k = last_three_mm
    prediction = RECURRENCE[0] * x_k + RECURRENCE[1] * x_km1 + RECURRENCE[2] * x_km2
    return np.clip(prediction, bounds_mm[:, 0], bounds_mm[:, 1])


@dataclass
class ReconstructionCheck:
    """Thesis fig. 4.2: errors of reconstructing deliberately removed valid samples."""

    gap_lengths: np.ndarray
    errors_mm: list[np.ndarray]
    """Per gap length, the distance (mm) of each reconstructed sample from the truth."""

    def metrics(self) -> dict:
        return {
            str(int(g)): {
                "mean_mm": float(e.mean()),
                "rms_mm": float(np.sqrt(np.mean(e**2))),
                "max_mm": float(e.max()),
                "samples": int(e.size),
            }
            for g, e in zip(self.gap_lengths, self.errors_mm, strict=True)
        }


def reconstruction_check(
    positions_mm: np.ndarray, valid: np.ndarray, rng: np.random.Generator, max_gap: int = 6, trials: int = 300
) -> ReconstructionCheck:
    """Remove ``trials`` random runs of each length 1..max_gap from valid stretches; refill; compare."""
    errors = []
    for length in range(1, max_gap + 1):
        window = length + 3
        ok = np.convolve(valid.astype(int), np.ones(window, dtype=int), mode="valid") == window
        candidates = np.nonzero(ok)[0]
        if candidates.size == 0:
            raise RepairError(f"no stretch of {window} valid samples to test gaps of length {length}")
        starts = rng.choice(candidates, size=min(trials, candidates.size), replace=False) + 2
        coefficients = gap_coefficients(length)
        per_gap = []
        for k in starts:
            anchors = positions_mm[[k - 2, k - 1, k + length]]
            estimate = coefficients @ anchors
            per_gap.append(np.linalg.norm(estimate - positions_mm[k : k + length], axis=1))
        errors.append(np.concatenate(per_gap))
    return ReconstructionCheck(np.arange(1, max_gap + 1), errors)
