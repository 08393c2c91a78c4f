"""The identification-length study: its grid, its statistics, the total-samples axis, and a
short real study on the twin through ``tdcr study identification-length``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import write_finished_cells

from tdcr.cli import main
from tdcr.errors import TdcrError
from tdcr.experiments.identification_length import cell_specs, run_length_study, summarise_cells
from tdcr.experiments.length_cells import CELL_RESULT, LengthStudyConfig
from tdcr.experiments.length_plots import learning_curves, parse_learning
from tdcr.io import write_json_atomic


def test_the_grid_is_every_length_excitation_and_seed_each_in_its_own_folder(tmp_path):
    config = LengthStudyConfig(lengths=(500, 2_000), excitations=("square", "multisine"), seeds=3)
    cells = cell_specs(config, tmp_path)
    assert len(cells) == 2 * 2 * 3
    assert len({cell["folder"] for cell in cells}) == len(cells)
    assert {(c["length"], c["excitation"], c["seed"]) for c in cells} == {
        (n, e, s) for n in (500, 2_000) for e in ("square", "multisine") for s in range(3)
    }
    # a cell runs the pipeline's stages with its own identification length and the study's budgets
    profile = config.profile(2_000)
    assert (profile.identification_samples, profile.validation_samples) == (2_000, 1_200)
    assert (profile.br_epochs, profile.lm_epochs, profile.mpc_horizon) == (15, 5, 20)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"lengths": (205,)}, r"each >= 206\. Got \[205\]"),  # the fit's shortest run
        ({"lengths": ()}, "lengths must be"),
        ({"excitations": ("chirp",)}, "excitations must be some of"),
        ({"seeds": 0}, "seeds must be >= 1"),
        ({"sim_expert_evaluations": 1}, "sim_expert_evaluations"),
    ],
)
def test_a_grid_that_cannot_run_is_refused(change, message):
    with pytest.raises(TdcrError, match=message):
        LengthStudyConfig(**change)


def test_the_summary_is_the_mean_over_seeds_and_counts_the_seeds_that_meet_the_targets(tmp_path):
    """Three seeds at one length: local errors 0.5, 0.8, 1.2 mm and skew RMS 3.9, 4.0, 4.5 mm
    with the longest cells' least lag bound 3.44 mm (the strictest): the targets (local ≤ 1,
    skew ≤ 4.14) hold for the first two seeds only; the mean is (0.5 + 0.8 + 1.2) / 3."""
    config = LengthStudyConfig(lengths=(500, 6_000), excitations=("square",), seeds=3)
    local, skew = {0: 0.5, 1: 0.8, 2: 1.2}, {0: 3.9, 1: 4.0, 2: 4.5}

    def figures(cell):
        short = cell["length"] == 500
        return {
            "local_steady_state_error_mm": local[cell["seed"]] if short else 0.3,
            "step_steady_state_error_mm": 1.0,
            "skew_rms_error_mm": skew[cell["seed"]] if short else 3.8,
            # a short run measures the lag less well; long ones by excitation (multisine: later)
            "lag_bound_rms_mm": 3.1 if short else {0: 3.44, 1: 3.6, 2: 3.77}[cell["seed"]],
        }

    cells = write_finished_cells(tmp_path, config, figures)
    results = [json.loads((Path(c["folder"]) / CELL_RESULT).read_text()) for c in cells]
    results[0]["narx"]["diverged"] = True  # seed 0 at 500: its free run diverged
    short, long = summarise_cells(results, config)
    assert short["mpc_local_steady_state_error_mm"]["mean"] == pytest.approx(2.5 / 3)
    low, high = short["mpc_local_steady_state_error_mm"]["ci95"]
    assert 0.5 <= low < 2.5 / 3 < high <= 1.2
    assert short["lag_bound_rms_mm"] == long["lag_bound_rms_mm"] == 3.44  # the longest cells' (the least)
    assert short["seeds_meeting_targets"] == 2 and long["seeds_meeting_targets"] == 3
    assert short["narx_diverged"] == 1 and long["narx_diverged"] == 0
    # the model's figures are over the stable seeds: every max error is 10 % in this study
    assert short["narx_max_error_percent_of_range"]["mean"] == 10.0


def write_study(folder: Path, arms: dict[str, dict], steps: list[int], scores: dict[str, list]) -> Path:
    """A study's ``study.json`` and ``study_config.json`` with these arms' curves."""
    folder.mkdir(parents=True)
    write_json_atomic(folder / "study_config.json", {"arms": arms})
    curves = {name: {"steps": steps, "scores_mm": scores[name]} for name in arms}
    write_json_atomic(folder / "study.json", {"threshold_mm": 5.0, "curves": curves})
    return folder / "study.json"


SCRATCH = {"init": None, "guide": None, "warm": {"prior_data": []}}


def test_warm_started_arms_start_at_the_samples_their_model_cost(tmp_path):
    """On the axis of total plant samples, an arm from scratch starts at 0 and an arm on a
    model at that model's identification samples (given, or its pipeline's)."""
    steps, scores = [0, 200, 400], {"random": [[30.0, 20.0, 10.0]], "mpc_residual": [[1.0, 0.8, 0.6]]}
    arms = {"random": SCRATCH, "mpc_residual": {**SCRATCH, "guide": ["mpc_controller.json"]}}
    study = write_study(tmp_path / "run" / "beyond", arms, steps, scores)
    curves = learning_curves([(study, 6_000)])
    assert curves["beyond/random"]["total_samples"] == [0, 200, 400]
    assert curves["beyond/mpc_residual"]["total_samples"] == [6_000, 6_200, 6_400]
    assert curves["beyond/mpc_residual"]["mean_mm"] == [1.0, 0.8, 0.6]
    with pytest.raises(TdcrError, match="give the identification samples"):
        learning_curves([(study, None)])
    # in a pipeline folder the cost is that pipeline's identification run
    write_json_atomic(
        tmp_path / "run" / "pipeline_config.json", {"profile": {"identification_samples": 1_500}}
    )
    assert learning_curves([(study, None)])["beyond/mpc_residual"]["offset"] == 1_500
    assert parse_learning(f"{study}=2000") == (study, 2_000)
    with pytest.raises(TdcrError, match="whole number"):
        parse_learning(f"{study}=many")


def test_a_rerun_reads_finished_cells_back_and_a_changed_grid_is_refused(tmp_path, capsys):
    """A finished study reruns without running a cell (its figure redrawn from the cells); the
    same folder with other options is refused in one line before anything is written."""
    config = LengthStudyConfig(lengths=(500,), excitations=("square",), seeds=2)
    figures = {
        "local_steady_state_error_mm": 0.4,
        "step_steady_state_error_mm": 1.0,
        "skew_rms_error_mm": 4.0,
        "lag_bound_rms_mm": 3.44,
    }
    write_finished_cells(tmp_path, config, lambda cell: figures)
    payload = run_length_study(config, tmp_path, progress=False)  # a cell that ran would need a twin
    assert payload["rows"][0]["mpc_local_steady_state_error_mm"]["mean"] == 0.4
    assert (tmp_path / "total_samples.png").stat().st_size > 10_000
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    args = ["study", "identification-length", "--lengths", "500", "--excitations", "square"]
    assert main([*args, "--seeds", "2", "--sim-expert-steps", "1000", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "cell_spec.json" in err and "sim_expert_steps" in err, err
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


@pytest.mark.slow
def test_a_short_study_on_the_twin_identifies_better_from_more_samples(tmp_path, capsys):
    """Two real cells on the default twin, 300 and 1,500 square-wave samples, with the quick
    profile's NARX and MPC: the longer identification's model free-runs the validation run
    closer (a 300-sample model may diverge, which counts as worse), MPC on it settles within
    2 mm of the local goal (6,000 samples give 0.37 mm), and a rerun runs nothing."""
    out = tmp_path / "study"
    args = ["study", "identification-length", "--lengths", "300,1500", "--excitations", "square"]
    args += ["--seeds", "1", "--workers", "2", "--json", "--out", str(out)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    short, long = printed["rows"]
    assert (short["length"], long["length"]) == (300, 1_500)
    assert long["narx_diverged"] == 0
    worse = short["narx_diverged"] == 1 or (
        short["narx_free_run_rmse_mm"]["mean"] > long["narx_free_run_rmse_mm"]["mean"]
    )
    assert worse, (short, long)
    assert long["mpc_local_steady_state_error_mm"]["mean"] < 2.0, long
    assert long["safety_interventions"] == 0
    study = json.loads((out / "identification_length.json").read_text())
    assert [cell["length"] for cell in study["cells"]] == [300, 1_500]
    assert np.isfinite(study["rows"][1]["lag_bound_rms_mm"])
    finished = {p: p.stat().st_mtime_ns for p in out.rglob(CELL_RESULT)}
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob(CELL_RESULT)} == finished


def test_a_cell_the_plant_stops_is_a_result_the_summary_lists_and_a_rerun_reads_back(tmp_path):
    """A twin whose tendons may carry at most 0.2 N (pretension 0.15 N): the excitation's first
    pulls exceed it, the safety layer stops the plant, and the recording cannot go on. The
    cell records why instead of failing the study; the summary leaves it out of the figures
    and lists it; the figure is still drawn; a rerun reads it back without running it."""
    from tdcr.experiments.length_cells import run_cell
    from tdcr.plant import TwinConfig

    weak = TwinConfig(tension_limit_n=0.2).to_dict()
    config = LengthStudyConfig(
        lengths=(300,), excitations=("square",), seeds=1, twin=weak, validation_samples=200
    )
    (cell,) = cell_specs(config, tmp_path)
    result = run_cell(cell)
    assert set(result) == {"length", "excitation", "seed", "failed"} and "safety layer" in result["failed"]
    payload = run_length_study(config, tmp_path, progress=False)
    (row,) = payload["rows"]
    assert row["seeds"] == 0 and row["failed"] == {"0": result["failed"]}
    assert "mpc_local_steady_state_error_mm" not in row and np.isnan(row["lag_bound_rms_mm"])
    assert (tmp_path / "total_samples.png").exists()
    assert json.loads((Path(cell["folder"]) / CELL_RESULT).read_text()) == result
