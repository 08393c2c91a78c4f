"""End to end on the twin, through the CLI: collect → repair → analyze → identify → validate."""

from __future__ import annotations

import json

import pytest

from tdcr.cli import main


def run_json(capsys, *args: str) -> dict:
    code = main([*args, "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


@pytest.mark.slow
def test_collect_repair_analyze_identify_validate(tmp_path, capsys):
    out = tmp_path / "sysid"
    collected = run_json(
        capsys, "sysid", "collect", "--samples", "2400", "--validation-samples", "600", "--out", str(out)
    )
    assert collected["identification"]["samples"] == 2400
    assert 0 < collected["identification"]["invalid_fraction"] < 0.2
    repaired = run_json(capsys, "sysid", "repair", str(out / "identification.parquet"))
    assert repaired["n_repaired"] > 0
    assert (
        repaired["reconstruction_error_by_gap_length"]["1"]["mean_mm"]
        < repaired["reconstruction_error_by_gap_length"]["6"]["mean_mm"]
    )
    source = out / "identification.repaired.parquet"
    analysis = run_json(capsys, "sysid", "analyze", str(source), "--out", str(out))
    assert abs(analysis["peak_lag_samples"]["A_to_x"] - 11) <= 2
    identified = run_json(
        capsys,
        "sysid",
        "identify",
        str(source),
        "--out",
        str(out / "model.npz"),
        "--br-epochs",
        "12",
        "--lm-epochs",
        "3",
    )
    assert identified["parameters"] == 20 * 51 + 3 * 21
    validated = run_json(
        capsys,
        "sysid",
        "validate",
        str(out / "model.npz"),
        str(out / "validation.parquet"),
        "--step",
        str(out / "step.parquet"),
        "--out",
        str(out),
    )
    # Even a short run beats the thesis's bound (max free-run error < 20 % of range) on x and y.
    for axis in "xy":
        assert validated["free_run_max_error_percent_of_range"][axis] < 20
        assert abs(validated["free_run_mean_error_mm"][axis]) < 3
    assert validated["step_response"]["plant"]["overshoot_percent"] > 20
    for name in ("validation", "validation_errors", "step_response"):
        assert (out / f"{name}.png").exists()


def test_corrupt_recording_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1 garbage")
    assert main(["sysid", "repair", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "bad.parquet" in err and "\n" not in err


def test_unrepaired_recording_cannot_be_identified(tmp_path, capsys):
    out = tmp_path / "s"
    run_json(capsys, "sysid", "collect", "--samples", "300", "--validation-samples", "100", "--out", str(out))
    assert (
        main(["sysid", "identify", str(out / "identification.parquet"), "--out", str(tmp_path / "m.npz")])
        == 2
    )
    assert "tdcr sysid repair" in capsys.readouterr().err
