"""The report's content: every figure present, each caption with the thesis's statement (and
where in the thesis) and our numbers, taken from the summary of the run shown."""

from __future__ import annotations

import html
import json
import re

import pytest

from tdcr.report.build import build_report
from tdcr.report.figures import figures


def metrics(rms, steady, overshoot, oscillation):
    """A rollout's metrics (as :meth:`tdcr.envs.evaluation.Rollout.metrics` names them)."""
    return {
        "rms_error_mm": rms,
        "steady_state_error_mm": steady,
        "overshoot_mm": overshoot,
        "oscillation_index_mm_s": oscillation,
        "return": -10 * rms,
    }


def write(folder, relative, payload):
    path = folder / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload))


def study(arms: dict, budget: int, seeds: int, verdicts: dict) -> dict:
    """A study.json as run_study writes it, per arm (final error, last RMS, seed 0's rollouts)."""
    return {
        "budget_steps": budget,
        "arms": {
            name: {
                "seeds": seeds,
                "final_error_mm_mean": final,
                "last_rollout_rms_error_mm_mean": final + 1,
                "last_rollout_oscillation_index_mm_s_mean": 10 * final,
            }
            for name, (final, _) in arms.items()
        },
        "verdicts": verdicts,
        "shown_rollouts": {name: shown for name, (_, shown) in arms.items()},
    }


def sim_expert(best_index: int, plant_rms: float) -> dict:
    evaluations = [
        {"step": 0, "score_mm": 41.7, "return": -90.0},
        {"step": 300, "score_mm": 12.3, "return": -20.5},
        {"step": 600, "score_mm": 14.9, "return": -25.0},
    ]
    return {
        "evaluations": evaluations,
        "best_evaluation": {"index": best_index, **evaluations[best_index]},
        "rollouts": {
            "step": {**metrics(12.34, 3.21, 4.56, 7.89), "plot": "x.png"},
            "skew": {**metrics(9.87, 2.46, 1.35, 36.9), "plot": "y.png"},
            "plant": {**metrics(plant_rms, 20.2, 8.8, 95.4), "plot": "z.png"},
        },
    }


UNDECIDED = {
    "sample_complexity": "budget too small to decide",
    "undecided_because": "2 seeds, a verdict needs at least 3",
    "fewer_steps_factor": None,
    "auc_lower_than_random_p": 0.1667,
}


def timed(metrics_: dict, median: float, p99: float) -> dict:
    return {**metrics_, "compute_median_ms": median, "compute_p99_ms": p99, "plot": "p.png"}


MPC_RUN = {
    "mpc_config": {"horizon": 20, "iterations": 3},
    "controllers": {
        "mpc": {
            "model": {
                "step": timed(metrics(8.56, 1.45, 3.1, 4.5), 2.58, 9.1),
                "skew": timed(metrics(4.06, 1.42, 0.2, 2.7), 2.52, 8.8),
            },
            "plant": {
                "step": {**timed(metrics(8.91, 1.33, 10.2, 10.1), 2.67, 7.2), "safety_interventions": {}},
                "skew": timed(metrics(4.09, 1.41, 0.9, 9.7), 2.61, 8.0),
            },
        },
        "student": {
            backend: {
                "step": timed(metrics(15.5, 9.87, 5.5, 32.6), 0.071, 0.2),
                "skew": timed(metrics(12.9, 7.7, 1.1, 20.4), 0.069, 0.19),
            }
            for backend in ("model", "plant")
        },
    },
}
"""mpc/mpc.json as the pipeline's mpc stage writes it (MPC beside the student)."""


def length_row(length: int, local: float, skew: float, met: int) -> dict:
    """A row of the identification-length study's summary (3 seeds)."""
    return {
        "length": length,
        "excitation": "square",
        "seeds": 3,
        "mpc_local_steady_state_error_mm": {"mean": local, "ci95": [local, local]},
        "mpc_skew_rms_error_mm": {"mean": skew, "ci95": [skew, skew]},
        "lag_bound_rms_mm": 3.48,
        "seeds_meeting_targets": met,
    }


LENGTHS = {
    "cost": "identification samples",
    "rows": [length_row(500, 2.4, 6.1, 0), length_row(2000, 0.21, 4.02, 3)],
}


CALIBRATION = {
    "estimates": {
        "transport_delay_s": {"start": 0.2, "estimate": 0.185, "std": 1e-4, "low": 0.18, "high": 0.19}
    },
    "validation": {
        "starting_twin_rmse_mm": {"x": 6.45, "y": 7.31, "z": 3.19},
        "calibrated_twin_rmse_mm": {"x": 0.101, "y": 0.1, "z": 0.103},
        "narx_rmse_mm": {"x": 3.43, "y": 3.49, "z": 1.61},
    },
    "self_check": {"met": True, "recovery": {}},
}
"""calibration/twin.calibration.json as the pipeline's calibrate stage writes it (shortened)."""


@pytest.fixture
def pipeline(tmp_path):
    """A pipeline folder with every stage's JSON and a placeholder image per figure."""
    write(
        tmp_path,
        "plant/characterisation.json",
        {
            "cross_correlation": {"plant_lag_samples": 11},
            "step_response": {"overshoot_percent": 42.3},
            "hysteresis": {"loop_area_with_friction_mm2": 123.4},
            "creep": {"rest_shift_creep_only_mm": 6.21},
            "dropouts": {"invalid_fraction": 0.039},
        },
    )
    write(
        tmp_path,
        "sysid/validation.json",
        {
            "free_run_rmse_mm": {"x": 1.23, "y": 2.34, "z": 1.95},
            "free_run_max_error_percent_of_range": {"x": 5.4, "y": 11.0, "z": 29.1},
            "free_run_mean_error_mm": {"x": 0.1, "y": -0.2, "z": 0.3},
            "one_step_rmse_mm": {"x": 0.2, "y": 0.2, "z": 0.1},
            "units": {"x": "mm", "y": "mm", "z": "mm"},
            "step_response": {"plant": {"overshoot_percent": 42.0}, "model": {"overshoot_percent": 34.0}},
        },
    )
    correlation = {"peak_lag_samples": {"A_to_x": 12}, "plant_lag_samples": 12, "plant_lag_pair": "A_to_x"}
    write(tmp_path, "sysid/correlation.json", correlation)
    write(tmp_path, "experts/experts.json", {"trajectories": 243, "seconds": 12.0, "tracking_cost": 1.5})
    last = {"final_rollout": metrics(30.0, 25.5, 2.0, 44.4)}
    write(
        tmp_path,
        "study/study.json",
        study(
            {
                "random": (25.0, last),
                "student": (18.0, {"final_rollout": metrics(20.0, 17.7, 1.0, 3.3)}),
                "sim_expert": (40.0, {"final_rollout": metrics(45.0, 38.8, 9.0, 99.9)}),
            },
            3000,
            2,
            {"student": UNDECIDED, "sim_expert": UNDECIDED},
        ),
    )
    best = {
        **last,
        "best_rollout": metrics(5.0, 4.44, 0.5, 6.6),
        "best_evaluation": {"index": 3, "step": 1800},
    }
    write(tmp_path, "local/study.json", study({"random": (7.5, best)}, 4000, 1, {}))
    write(
        tmp_path,
        "global/study.json",
        study({"random": (55.5, last), "shaped": (44.4, last)}, 4000, 1, {"shaped": UNDECIDED}),
    )
    decided = {
        "sample_complexity": "reduced",
        "fewer_steps_factor": 4.5,
        "auc_lower_than_random_p": 0.004,
    }
    write(
        tmp_path,
        "beyond/study.json",
        study({"random": (41.0, last), "residual": (3.3, last)}, 8000, 5, {"residual": decided}),
    )
    write(tmp_path, "sim_expert/sim_expert.json", sim_expert(1, 33.1))
    write(tmp_path, "robust_sim_expert/sim_expert.json", sim_expert(2, 21.7))
    write(tmp_path, "mpc/mpc.json", MPC_RUN)
    write(tmp_path, "calibration/twin.calibration.json", CALIBRATION)
    write(tmp_path, "identification_length/identification_length.json", LENGTHS)
    for figure in figures({}):
        image = tmp_path / figure.file
        image.parent.mkdir(parents=True, exist_ok=True)
        image.write_bytes(b"\x89PNG placeholder")
    return tmp_path


def captions(report: str) -> dict[str, str]:
    """Figure file's alt text (its title) → caption text (unescaped)."""
    found = re.findall(r"<img src='[^']*' alt='([^']*)'><figcaption>(.*?)</figcaption>", report)
    return {html.unescape(title): html.unescape(re.sub("<[^>]+>", "", text)) for title, text in found}


def test_every_figure_is_in_the_report_with_the_thesis_statement_and_our_numbers(pipeline):
    summary = build_report(pipeline)
    listed = figures(summary)
    shown = captions((pipeline / "report.html").read_text())
    assert summary["missing_figures"] == []
    assert len(shown) == len(listed) == 29
    for figure in listed:
        caption = shown[figure.title]
        assert caption.startswith(f"Fig. {figure.thesis_id}: {figure.title}.")
        assert "Thesis: —" not in caption and "Ours: —" not in caption, caption
        thesis, ours = caption.split(" Ours: ")
        assert "Thesis: " in thesis
    by_id = {figure.thesis_id: shown[figure.title] for figure in listed}  # beyond, twin: 2 each
    for thesis_id in ("4.10", "4.11", "4.12", "4.13", "4.14", "4.15", "4.16", "4.17", "4.17+", "B.1"):
        thesis = by_id[thesis_id].split(" Ours: ")[0]
        assert re.search(r"§\d|App\. B", thesis), thesis  # where in the thesis it says so

    calibrated = shown["The twin calibrated from the identification run, replaying the validation run"]
    assert calibrated.endswith(
        "Ours: starting twin RMSE x 6.45, y 7.31, z 3.19 mm; calibrated twin RMSE x 0.10, y 0.10, z 0.10 mm; "
        "NARX RMSE x 3.43, y 3.49, z 1.61 mm; self-check met."
    ), calibrated
    assert summary["calibration"]["estimates"] == {"transport_delay_s": 0.185}

    expert = summary["sim_expert"]
    step, skew = expert["rollouts"]["step"], expert["rollouts"]["skew"]
    assert step["rms_error_mm"] == 12.34 and expert["best_evaluation"]["step"] == 300  # read, not invented
    narx = summary["narx"]
    shown_study = summary["sample_complexity"]["shown_rollouts"]
    local = summary["local"]["shown_rollouts"]["random"]
    expected = {
        "3.8": [f"peak at {summary['analysis']['plant_lag_samples']} samples (A→x)"],
        "4.1": [f"shift {summary['plant']['creep_rest_shift_mm']:.2f} mm"],
        "4.3": [f"{axis} {narx['free_run_max_error_percent_of_range'][axis]:.1f} %" for axis in "xyz"],
        "4.4": [f"overshoot plant {narx['step_overshoot_percent']['plant']:.1f} %"],
        "4.10": [
            f"{expert['evaluations']} evaluations",
            f"{expert['first_evaluation']['score_mm']:.1f} mm at step 0",
            f"{expert['last_evaluation']['score_mm']:.1f} mm at step {expert['last_evaluation']['step']}",
            "the sim expert is the best by validation, evaluation 2 "
            f"(step 300, {expert['best_evaluation']['score_mm']:.1f} mm)",
        ],
        "4.11": [
            "best policy (evaluation 2, step 300)",
            f"RMS {step['rms_error_mm']:.1f} mm",
            f"steady state {step['steady_state_error_mm']:.1f} mm",
            f"overshoot {step['overshoot_mm']:.1f} mm",
        ],
        "4.12": [
            "best policy (evaluation 2, step 300)",
            f"RMS {skew['rms_error_mm']:.1f} mm",
            f"oscillation {skew['oscillation_index_mm_s']:.1f} mm/s",
        ],
        "4.13": [
            "3000 plant steps × 2 seeds",
            "student: budget too small to decide (2 seeds, a verdict needs at least 3)",
        ],
        "4.14": [
            f"{arm}: steady state {r['final_rollout']['steady_state_error_mm']:.1f} mm, oscillation "
            f"{r['final_rollout']['oscillation_index_mm_s']:.1f} mm/s"
            for arm, r in shown_study.items()
        ],
        "4.15": [f"final {summary['local']['arms']['random']['final_error_mm_mean']:.2f} mm"],
        "4.16": [
            f"best policy (evaluation 4, step {local['best_evaluation']['step']})",
            f"steady state {local['best_rollout']['steady_state_error_mm']:.1f} mm",
            f"last policy {local['final_rollout']['steady_state_error_mm']:.1f} mm",
        ],
        "4.17": [f"final RMS {summary['global']['arms']['random']['final_error_mm_mean']:.1f} mm"],
        "B.1": [f"{axis} {narx['free_run_rmse_mm'][axis]:.2f} mm" for axis in "xyz"]
        + [f"{axis} {narx['free_run_max_error_percent_of_range'][axis]:.1f} %" for axis in "xyz"],
    }
    for thesis_id, numbers in expected.items():
        ours = by_id[thesis_id].split(" Ours: ")[1]
        for number in numbers:
            assert number in ours, (thesis_id, number, ours)
    beyond = [shown[f.title].split(" Ours: ")[1] for f in listed if f.thesis_id == "beyond"]
    assert "8000 plant steps × 5 seeds: residual: reduced, 4.5× fewer steps (AUC p = 0.004)" in beyond[0]
    zero_shot = summary["sim_experts_zero_shot_on_plant"]
    for name in ("sim_expert", "robust_sim_expert"):
        assert f"{name}: RMS {zero_shot[name]['rms_error_mm']:.1f} mm" in beyond[1]
    assert "issue" not in (pipeline / "report.html").read_text().split("<h2>Summary</h2>")[0]


def test_mpc_sits_beside_the_learned_controllers_with_the_stages_numbers(pipeline):
    summary = build_report(pipeline)
    report = (pipeline / "report.html").read_text()
    controllers = MPC_RUN["controllers"]
    for name, runs in controllers.items():  # the summary keeps the stage's numbers unchanged
        for backend, references in runs.items():
            for reference, run in references.items():
                kept = summary["controllers"][name][backend][reference]
                assert kept == {
                    k: v for k, v in run.items() if k not in ("plot", "return", "safety_interventions")
                }
    shown = captions(report)
    title = "MPC on the identified model, on the plant ({} reference)"
    twin_step = shown[title.format("12-goal step")].split(" Ours: ")[1]
    assert twin_step.startswith("MPC: steady state 1.3 mm, RMS 8.9 mm, oscillation 10.1 mm/s, 2.67 / 7.20 ms")
    assert "student: steady state 9.9 mm, RMS 15.5 mm, oscillation 32.6 mm/s, 0.07 / 0.20 ms" in twin_step
    twin_skew = shown[title.format("skew-sine")].split(" Ours: ")[1]
    assert twin_skew.startswith("MPC: steady state 1.4 mm, RMS 4.1 mm, oscillation 9.7 mm/s")
    beyond = shown["Warm starts beyond the thesis, all arms on the plant"]
    assert beyond.endswith("MPC on the plant's 12-goal step reference: steady state 1.3 mm.")
    table = report.split("<h2>Controllers on the evaluation protocol</h2>")[1].split("</table>")[0]
    rows = [re.findall(r"<td>([^<]*)</td>", row) for row in re.findall(r"<tr>(.*?)</tr>", table)[1:]]
    assert rows[0] == ["MPC", "model", "1.45", "8.56", "4.50", "4.06", "2.70", "2.580 / 9.100"]
    assert rows[1] == ["MPC", "twin", "1.33", "8.91", "10.10", "4.09", "9.70", "2.670 / 7.200"]
    assert [row[:2] for row in rows[2:]] == [["student", "model"], ["student", "twin"]]
    assert rows[3][2:] == ["9.87", "15.50", "32.60", "12.90", "20.40", "0.071 / 0.200"]


def test_the_report_leaves_the_controller_table_out_without_the_mpc_stage(pipeline):
    (pipeline / "mpc" / "mpc.json").unlink()
    summary = build_report(pipeline)
    assert "controllers" not in summary
    assert "Controllers on the evaluation protocol" not in (pipeline / "report.html").read_text()


def test_the_identification_length_caption_gives_each_length_and_where_the_targets_hold(pipeline):
    build_report(pipeline)
    caption = captions((pipeline / "report.html").read_text())[
        "Controller error against total plant samples (identification + learning)"
    ]
    assert "500 square: local 2.40 mm, skew RMS 6.10 mm" in caption
    assert "2000 square: local 0.21 mm, skew RMS 4.02 mm" in caption
    assert caption.endswith("skew ≤ lag bound + 0.7 mm: 2000 square.")
