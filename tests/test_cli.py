"""The command line: JSON output, files written, one-line errors with exit status 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import mujoco
import pytest

from tdcr.cli import main


def run_json(capsys, *args: str) -> dict:
    assert main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_console_script_prints_help_and_info_json():
    help_text = subprocess.run(
        [sys.executable, "-m", "tdcr.cli", "plant", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for command in ("info", "sweep", "characterise", "export"):
        assert command in help_text
    info = json.loads(
        subprocess.run(
            [sys.executable, "-m", "tdcr.cli", "plant", "info", "--json"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    assert info["rate_hz"] == 40.0
    assert info["tendon_limit_mm"] == 8.0
    assert set(info["workspace_mm"]) == {"x", "y", "z"}
    low, high = info["workspace_mm"]["x"]
    assert low < -50 and high > 50


def test_info_table_for_humans_holds_the_json_values(capsys):
    info = run_json(capsys, "plant", "info")
    assert main(["plant", "info"]) == 0
    table = dict(line.split(maxsplit=1) for line in capsys.readouterr().out.splitlines())
    workspace = info.pop("workspace_mm")
    assert set(table) == {*info, *(f"workspace_mm.{axis}" for axis in "xyz")}
    for key, value in info.items():  # numbers printed to 4 significant digits
        assert (
            table[key] == value
            if isinstance(value, str)
            else float(table[key]) == pytest.approx(value, rel=5e-4)
        )
    for axis, bounds in workspace.items():
        printed = [float(v) for v in table[f"workspace_mm.{axis}"].strip("[]").split(",")]
        assert printed == pytest.approx(bounds, rel=5e-4)


def test_sweep_writes_csv_plot_and_config(tmp_path, capsys):
    out = tmp_path / "sweep"
    payload = run_json(capsys, "plant", "sweep", "--grid", "2", "--extent", "0.5", "--out", str(out))
    assert payload["points"] == 4
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(float(r["a_mm"]), float(r["b_mm"])) for r in rows] == [(-4, -4), (-4, 4), (4, -4), (4, 4)]
    assert float(rows[3]["x_mm"]) > 20 and float(rows[0]["x_mm"]) < -20
    assert (out / "sweep.png").stat().st_size > 10_000
    assert json.loads((out / "config.json").read_text())["seed"] == 0


def test_existing_results_are_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "sweep.csv").write_text("precious")
    assert main(["plant", "sweep", "--grid", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {out / 'sweep.csv'} exists; choose another --out or pass --force to overwrite"
    assert (out / "sweep.csv").read_text() == "precious"


def test_bad_config_is_one_line_and_exit_2(tmp_path, capsys):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"youngs_modulus_pa": -3}))
    assert main(["plant", "info", "--config", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "youngs_modulus_pa" in err


def test_debug_shows_the_traceback(tmp_path):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"nope": 1}))
    result = subprocess.run(
        [sys.executable, "-m", "tdcr.cli", "--debug", "plant", "info", "--config", str(config)],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    assert "Traceback" in result.stderr


def test_export_writes_loadable_mjcf(tmp_path, capsys):
    out = tmp_path / "twin.xml"
    assert main(["plant", "export", "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.ntendon == 4


@pytest.mark.slow
def test_characterise_writes_every_plot_and_figure(tmp_path, capsys):
    out = tmp_path / "fidelity"
    payload = run_json(capsys, "plant", "characterise", "--out", str(out))
    assert abs(payload["cross_correlation"]["plant_lag_samples"] - 11) <= 2
    assert set(payload["plots"]) == {
        "static_map",
        "cross_correlation",
        "step_response",
        "hysteresis",
        "creep",
        "dropouts",
    }
    for path in payload["plots"].values():
        assert Path(path).stat().st_size > 10_000
    saved = json.loads((out / "characterisation.json").read_text())
    assert saved["hysteresis"] == payload["hysteresis"]
