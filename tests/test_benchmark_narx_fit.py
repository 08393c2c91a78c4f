"""``benchmarks/narx_fit.py`` at smoke size: it runs, and its old-vs-new table adds up."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "narx_fit.py"
NUMBER = r"([0-9]+\.[0-9]+)"


def test_the_narx_fit_benchmark_prints_old_and_new_side_by_side(tmp_path):
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--data", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=SCRIPT.parents[1],
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    assert "CPU: " in out and "load average" in out
    for label in ("stage 1 \\(trainbr\\)", "stage 2 \\(closed loop\\)", "fit \\(total\\)"):
        row = re.search(rf"{label}\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}x", out)
        assert row, f"no timing row {label!r} in:\n{out}"
        old, new, ratio = map(float, row.groups())
        assert old > 0 and new > 0 and ratio > 0
        # all three rounded to 2 decimals: the unrounded old and new lie within 0.005 of the
        # printed ones, so their quotient between these bounds, the printed ratio within 0.005 of it
        assert (old - 0.005) / (new + 0.005) - 0.005 <= ratio <= (old + 0.005) / (new - 0.005) + 0.005
    rmse = {
        name: [
            float(value)
            for value in re.search(rf"free-run RMSE mm {name} x=(\S+) y=(\S+) z=(\S+)", out).groups()
        ]
        for name in ("old", "new")
    }
    # The same training on the same data, old and new normal equations: the same model.
    assert rmse["new"] == pytest.approx(rmse["old"], rel=0.02)
