"""Calibrating the twin from a recording (``tdcr plant calibrate``): recovery of drawn twins,
resume after a kill, refusal of recordings of another robot."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for_event

from tdcr.cli import main
from tdcr.errors import TdcrError
from tdcr.executors import worker_pool
from tdcr.plant.config import SectionConfig, TwinConfig
from tdcr.plant.twin import MujocoTwin
from tdcr.sysid.calibrate import calibration_paths, run_calibrate
from tdcr.sysid.calibration import CalibrationSettings
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig
from tdcr.sysid.identifiability import TOLERANCES, drawn_twin, recovery
from tdcr.sysid.replay import with_parameters

ROOT = Path(__file__).resolve().parents[1]


def record(config: TwinConfig, path: Path, samples: int, seed: int = 1) -> Path:
    return collect_run(MujocoTwin(config), ExcitationConfig(kind="square", seed=seed), samples, path)


def test_a_drawn_twin_is_recovered_from_a_short_recording(tmp_path):
    """A twin with every default-free parameter drawn away from the defaults (tracker noise
    and dropouts on), 10 s of square-wave excitation: the calibration from the defaults finds
    each parameter within its tolerance, and replays both runs to the tracker's noise."""
    truth = drawn_twin(TwinConfig(seed=5), np.random.default_rng(2026))
    ident = record(truth, tmp_path / "ident.parquet", 400)
    validation = record(truth, tmp_path / "validation.parquet", 200, seed=2)
    summary = run_calibrate(
        ident,
        tmp_path / "twin.json",
        TwinConfig(),
        CalibrationSettings(),
        validation,
        workers=1,
        progress=False,
    )
    calibrated = TwinConfig.load(tmp_path / "twin.json")
    table = recovery(truth, calibrated, list(TOLERANCES))
    assert all(row["met"] for row in table.values()), table
    # A perfect replay leaves the tracker's white noise (σ = 0.1 mm): the RMSE of ~390 such
    # samples is within 4 % of σ (1 / sqrt(2n)); 1.5 σ leaves room for the estimates' error.
    noise = truth.tracker.position_noise_mm
    assert max(summary["identification_rmse_mm"].values()) < 1.5 * noise
    errors = summary["validation"]
    assert max(errors["calibrated_twin_rmse_mm"].values()) < 1.5 * noise
    assert min(errors["starting_twin_rmse_mm"].values()) > 10 * noise  # the defaults are far off
    assert summary["convergence"]["converged"], summary["convergence"]
    for name, row in summary["estimates"].items():
        assert row["low"] <= row["estimate"] <= row["high"] and row["std"] > 0, name
    assert calibration_paths(tmp_path / "twin.json")["figure"].stat().st_size > 0
    assert not calibration_paths(tmp_path / "twin.json")["journal"].exists()


def calibrate_args(recording: Path, out: Path) -> list[str]:
    free = ("--free", "transport_delay_s", "--free", "youngs_modulus_pa", "--free", "damping_time_s")
    return ["plant", "calibrate", str(recording), "--out", str(out), *free, "--workers", "1", "--json"]


def test_a_killed_calibration_resumes_from_its_journal_to_the_same_result(tmp_path):
    """Killed (SIGKILL) after a few twin runs, a rerun replays the journal and ends where an
    uninterrupted calibration ends, bit for bit."""
    truth = TwinConfig(transport_delay_s=0.2, youngs_modulus_pa=33e6, damping_time_s=0.03)
    recording = record(truth, tmp_path / "ident.parquet", 120)
    assert main(calibrate_args(recording, tmp_path / "whole" / "twin.json")) == 0

    out = tmp_path / "killed" / "twin.json"
    journal = calibration_paths(out)["journal"]
    command = [sys.executable, "-m", "tdcr.cli", *calibrate_args(recording, out)]
    process = subprocess.Popen(command, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL)
    wait_for_event(lambda: len(list(journal.glob("*.npz"))) >= 4, process, poll_s=0.01)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not out.exists()
    journaled = len(list(journal.glob("*.npz")))

    assert main(calibrate_args(recording, out)) == 0
    assert out.read_text() == (tmp_path / "whole" / "twin.json").read_text()
    summary = json.loads(calibration_paths(out)["summary"].read_text())
    assert summary["twin_runs_replayed"] >= journaled
    assert not journal.exists()


def test_a_recording_of_another_robot_is_refused_before_anything_is_written(tmp_path, capsys):
    """An endoscope recording against a two-section starting config: exit 2, one line naming
    the mismatch, no output and no journal."""
    recording = record(TwinConfig(), tmp_path / "ident.parquet", 60)
    two_sections = tmp_path / "two.json"
    two_sections.write_text((ROOT / "examples" / "two_section.json").read_text())
    out = tmp_path / "out" / "twin.json"
    code = main(["plant", "calibrate", str(recording), "--config", str(two_sections), "--out", str(out)])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1
    assert "commands are ['A', 'B']" in error and "'A1'" in error
    assert not (tmp_path / "out").exists()


def test_a_recording_at_another_rate_is_refused(tmp_path):
    recording = record(TwinConfig(), tmp_path / "ident.parquet", 60)
    with pytest.raises(TdcrError, match=r"recorded at 40\.0 Hz but the starting twin runs at 20\.0 Hz"):
        run_calibrate(recording, tmp_path / "t.json", TwinConfig(control_rate_hz=20.0), CalibrationSettings())


def test_a_new_youngs_modulus_scales_a_sections_own_modulus_by_the_same_ratio():
    start = TwinConfig(
        backbone_length_m=0.2,
        n_segments=20,
        sections=(
            SectionConfig(0.1, 10),
            SectionConfig(0.1, 10, tendon_angle_deg=45.0, youngs_modulus_pa=60e6),
        ),
    )
    changed = with_parameters(start, {"youngs_modulus_pa": 33e6})
    assert changed.youngs_modulus_pa == 33e6
    assert changed.sections[0].youngs_modulus_pa is None
    assert changed.sections[1].youngs_modulus_pa == pytest.approx(66e6, rel=1e-12)


def test_settings_refuse_an_unknown_or_repeated_parameter():
    with pytest.raises(TdcrError, match="cannot calibrate \\['tendon_offset_m'\\]"):
        CalibrationSettings(free=("tendon_offset_m",))
    with pytest.raises(TdcrError, match="names one twice"):
        CalibrationSettings(free=("tip_mass_kg", "tip_mass_kg"))


def test_commands_beyond_the_starting_twins_tendon_limit_are_refused(tmp_path):
    """A replay would clip them silently: refused, naming the limit to set."""
    recording = record(TwinConfig(), tmp_path / "ident.parquet", 60)
    with pytest.raises(TdcrError, match=r"beyond the starting twin's tendon limit ±4\.0 mm"):
        run_calibrate(recording, tmp_path / "t.json", TwinConfig(tendon_limit_mm=4.0), CalibrationSettings())
    assert not (tmp_path / "t.json.partial").exists()


def sleep_then_return(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_a_worker_pool_returns_results_in_input_order_whatever_order_they_finish_in():
    """The first jobs take longest, so two workers finish them last."""
    delays = [0.4, 0.3, 0.0, 0.0, 0.0]
    with worker_pool("local", 2) as pool:
        finished = [index for index, _ in pool.unordered(sleep_then_return, delays)]
        assert finished != sorted(finished)
        assert pool.map(sleep_then_return, delays) == delays
