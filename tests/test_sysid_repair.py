"""Gap repair: the appendix's coefficients, exactness on linear signals, edges, online extrapolation."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr.sysid.repair import (
    OnlineExtrapolator,
    RepairError,
    find_gaps,
    gap_coefficients,
    reconstruction_check,
    repair_positions,
)

APPENDIX = {
    1: [[-1 / 5, 4 / 5, 2 / 5]],  # SPEC erratum of thesis eq. 3.1
    2: [[-5 / 17, 18 / 17, 4 / 17], [-4 / 17, 11 / 17, 10 / 17]],  # A.7, A.8
    3: [[-17 / 49, 58 / 49, 8 / 49], [-18 / 49, 47 / 49, 20 / 49], [-11 / 49, 26 / 49, 34 / 49]],  # A.4-A.6
}


@pytest.mark.parametrize("length", [1, 2, 3])
def test_recurrence_reproduces_the_appendix(length):
    np.testing.assert_allclose(gap_coefficients(length), APPENDIX[length], atol=1e-12)


def test_misprinted_equation_would_not_preserve_a_constant():
    printed = [Fraction(-1, 2), Fraction(2), Fraction(2, 5)]  # thesis eq. 3.1 as printed
    assert sum(printed) == Fraction(19, 10)
    assert gap_coefficients(1).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("length", range(1, 9))
def test_every_rule_preserves_constants_and_lines(length):
    coefficients = gap_coefficients(length)
    np.testing.assert_allclose(coefficients.sum(axis=1), 1.0, atol=1e-12)
    # A line x = t through t = -2, -1, length is reproduced at 0..length-1.
    np.testing.assert_allclose(coefficients @ np.array([-2.0, -1.0, length]), np.arange(length), atol=1e-12)


def test_long_gaps_are_exact_for_quadratics():
    t = np.arange(40, dtype=float)
    signal = np.column_stack([0.3 * t**2 - t, -0.1 * t**2, np.full_like(t, 5.0)])
    known = np.ones(40, dtype=bool)
    known[10:16] = False  # 6 missing: the quadratic rule
    result = repair_positions(signal, known)
    np.testing.assert_allclose(result.positions_mm, signal, atol=1e-9)


def test_linear_signal_with_mixed_gaps_is_repaired_exactly():
    t = np.arange(100, dtype=float)
    signal = np.column_stack([2 * t + 1, -0.5 * t, np.full_like(t, -200.0)])
    known = np.ones(100, dtype=bool)
    for start, length in [(5, 1), (9, 2), (15, 3), (25, 4), (40, 7), (60, 1), (62, 1)]:
        known[start : start + length] = False
    result = repair_positions(np.where(known[:, None], signal, np.nan), known)
    np.testing.assert_allclose(result.positions_mm, signal, atol=1e-9)
    np.testing.assert_array_equal(result.repaired, ~known)
    assert result.gap_counts == {"1": 3, "2": 1, "3": 1, ">3": 2}


def test_edges_are_trimmed_to_anchorable_samples():
    signal = np.arange(30, dtype=float)[:, None].repeat(3, axis=1)
    known = np.ones(30, dtype=bool)
    known[[0, 2]] = False  # sample 1 alone cannot anchor: the first pair is (3, 4)
    known[27:] = False
    result = repair_positions(signal, known)
    assert (result.start, result.stop) == (3, 27)
    assert len(result.positions_mm) == 24


def test_mostly_invalid_run_is_refused():
    known = np.zeros(100, dtype=bool)
    known[:40] = True
    with pytest.raises(RepairError, match=r"60\.0 % of the samples are invalid"):
        repair_positions(np.zeros((100, 3)), known)


def test_no_anchor_pair_is_refused():
    known = np.array([True, False] * 10)
    with pytest.raises(RepairError, match="two consecutive valid"):
        repair_positions(np.zeros((20, 3)), known)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=8, max_size=80))
def test_repair_never_changes_measured_samples_and_leaves_no_gap(mask):
    known = np.array(mask)
    t = np.arange(len(known), dtype=float)
    signal = np.column_stack([np.sin(t / 3), t, np.cos(t / 5)])
    try:
        result = repair_positions(np.where(known[:, None], signal, np.nan), known, max_invalid_fraction=0.7)
    except RepairError:
        return
    kept = known[result.start : result.stop]
    assert np.all(np.isfinite(result.positions_mm))
    np.testing.assert_array_equal(result.positions_mm[kept], signal[result.start : result.stop][kept])
    np.testing.assert_array_equal(result.repaired, ~kept)
    assert kept[0] and kept[1] and kept[-1]


def test_find_gaps():
    assert find_gaps(np.array([1, 0, 0, 1, 0, 1, 1, 0], dtype=bool)) == [(1, 2), (4, 1), (7, 1)]


def test_online_extrapolation_continues_a_line_and_clips():
    bounds = np.array([[-10.0, 10.0], [-10.0, 10.0], [-10.0, 10.0]])
    extrapolator = OnlineExtrapolator(bounds)
    for k in range(3):
        extrapolator.update(np.array([2.0 * k, 0.0, 0.0]))
    position, extrapolated = extrapolator.update(None)
    assert extrapolated
    np.testing.assert_allclose(position, [6.0, 0.0, 0.0])
    # 2.5·x[k] − 2·x[k−1] + 0.5·x[k−2]: 8, 10, then 12 clipped to the workspace edge.
    following = [extrapolator.update(None)[0][0] for _ in range(3)]
    assert following == pytest.approx([8.0, 10.0, 10.0])
    assert extrapolator.extrapolated_count == 4


def test_online_extrapolation_needs_a_first_position():
    extrapolator = OnlineExtrapolator(np.array([[-1.0, 1.0]] * 3))
    with pytest.raises(RepairError, match="first reading is invalid"):
        extrapolator.update(None)
    extrapolator.update(np.zeros(3))
    np.testing.assert_array_equal(extrapolator.update(None)[0], np.zeros(3))  # holds with < 3 samples


def test_reconstruction_error_grows_with_gap_length_on_a_smooth_signal():
    t = np.arange(2000) / 40.0
    signal = np.column_stack([30 * np.sin(2 * np.pi * 1.5 * t), 20 * np.cos(2 * np.pi * 0.7 * t), 0 * t])
    check = reconstruction_check(
        signal, np.ones(2000, dtype=bool), np.random.default_rng(0), max_gap=6, trials=100
    )
    means = [e.mean() for e in check.errors_mm]
    assert means[0] < means[1] < means[2]
    assert means[0] < 1.0  # one missing sample of a 1.5 Hz, 30 mm sine
    assert set(check.metrics()) == {"1", "2", "3", "4", "5", "6"}


def test_reconstruction_of_a_line_is_exact():
    line = np.column_stack([np.arange(500.0), np.zeros(500), np.ones(500)])
    check = reconstruction_check(
        line, np.ones(500, dtype=bool), np.random.default_rng(1), max_gap=5, trials=50
    )
    assert max(e.max() for e in check.errors_mm) < 1e-9
