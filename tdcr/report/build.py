"""Build ``DIR/report.html`` (images embedded) and ``DIR/summary.json`` from a pipeline folder.

Every thesis figure the pipeline regenerates gets a caption that puts the thesis's claim
and our measurement side by side; the numbers come from the stages' JSON files.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

from tdcr.io import write_json_atomic, write_text_atomic
from tdcr.report.captions import CONTROLLER_METRICS, fmt
from tdcr.report.figures import figures


def _load(folder: Path, relative: str) -> dict:
    path = folder / relative
    return json.loads(path.read_text()) if path.exists() else {}


def summarise(folder: Path) -> dict[str, Any]:
    """The headline numbers of every stage (missing stages are left out)."""
    characterisation = _load(folder, "plant/characterisation.json")
    validation = _load(folder, "sysid/validation.json")
    correlation = _load(folder, "sysid/correlation.json")
    experts = _load(folder, "experts/experts.json")
    study = _load(folder, "study/study.json")
    local = _load(folder, "local/study.json")
    global_ = _load(folder, "global/study.json")
    beyond = _load(folder, "beyond/study.json")
    summary: dict[str, Any] = {}
    if characterisation:
        summary["plant"] = {
            "cross_correlation_peak_samples": characterisation["cross_correlation"]["plant_lag_samples"],
            "step_overshoot_percent": characterisation["step_response"]["overshoot_percent"],
            "hysteresis_loop_area_mm2": characterisation["hysteresis"]["loop_area_with_friction_mm2"],
            "creep_rest_shift_mm": characterisation["creep"]["rest_shift_creep_only_mm"],
            "invalid_fraction": characterisation["dropouts"]["invalid_fraction"],
        }
    if correlation:
        summary["analysis"] = {
            key: correlation[key] for key in ("peak_lag_samples", "plant_lag_samples", "plant_lag_pair")
        }
    if validation:
        summary["narx"] = {
            key: validation[key]
            for key in (
                "free_run_rmse_mm",
                "free_run_max_error_percent_of_range",
                "free_run_mean_error_mm",
                "one_step_rmse_mm",
                "units",
            )
            if key in validation
        }
        if "step_response" in validation:
            summary["narx"]["step_overshoot_percent"] = {
                "plant": validation["step_response"]["plant"]["overshoot_percent"],
                "model": validation["step_response"]["model"]["overshoot_percent"],
            }
    if experts:
        summary["experts"] = {
            "trajectories": experts["trajectories"],
            "seconds": experts["seconds"],
            "tracking_cost": experts["tracking_cost"],
        }
    for name, data in (
        ("sample_complexity", study),
        ("local", local),
        ("global", global_),
        ("beyond", beyond),
    ):
        if data:
            summary[name] = {
                "arms": data["arms"],
                "verdicts": data.get("verdicts", {}),
                "budget_steps": data.get("budget_steps"),
                "shown_rollouts": data.get("shown_rollouts", {}),
            }
    if sim_expert := _load(folder, "sim_expert/sim_expert.json"):
        summary["sim_expert"] = _sim_expert_summary(sim_expert)
    zero_shot = {
        name: {k: v for k, v in experts["rollouts"]["plant"].items() if k != "plot"}
        for name in ("sim_expert", "robust_sim_expert")
        if (experts := _load(folder, f"{name}/sim_expert.json"))
    }
    if zero_shot:
        summary["sim_experts_zero_shot_on_plant"] = zero_shot
    if calibration := _load(folder, "calibration/twin.calibration.json"):
        summary["calibration"] = {
            "estimates": {name: row["estimate"] for name, row in calibration["estimates"].items()},
            **{key: calibration[key] for key in ("validation", "self_check") if key in calibration},
        }
    if lengths := _load(folder, "identification_length/identification_length.json"):
        summary["identification_length"] = {"rows": lengths["rows"], "cost": lengths["cost"]}
    if mpc := _load(folder, "mpc/mpc.json"):
        summary["mpc_config"] = mpc["mpc_config"]
        summary["controllers"] = controllers_summary(mpc["controllers"])
    return summary


def controllers_summary(controllers: dict) -> dict:
    """Per controller, backend and reference the metrics the report shows (:data:`CONTROLLER_METRICS`)."""
    return {
        name: {
            backend: {
                reference: {key: run[key] for key in CONTROLLER_METRICS if key in run}
                for reference, run in references.items()
            }
            for backend, references in runs.items()
        }
        for name, runs in controllers.items()
    }


def controller_table(controllers: dict) -> str:
    """HTML table: each controller on the model and on the plant, on both references, with
    its compute per step (the run on the step reference)."""
    head = (
        "<tr><th>controller</th><th>on</th><th>step: steady state (mm)</th><th>step: RMS (mm)</th>"
        "<th>step: oscillation (mm/s)</th><th>skew-sine: RMS (mm)</th><th>skew-sine: oscillation (mm/s)</th>"
        "<th>compute per step, median / p99 (ms)</th></tr>"
    )
    rows = []
    for name, runs in controllers.items():
        for backend, references in runs.items():
            step, skew = references.get("step", {}), references.get("skew", {})
            cells = [
                "MPC" if name == "mpc" else name,
                "twin" if backend == "plant" else backend,
                *(fmt(step.get(key, float("nan")), 2) for key in CONTROLLER_METRICS[:3]),
                *(fmt(skew.get(key, float("nan")), 2) for key in CONTROLLER_METRICS[1:3]),
                f"{fmt(step.get('compute_median_ms', float('nan')), 3)} / "
                f"{fmt(step.get('compute_p99_ms', float('nan')), 3)}",
            ]
            rows.append("<tr>" + "".join(f"<td>{html.escape(cell)}</td>" for cell in cells) + "</tr>")
    return (
        "<h2>Controllers on the evaluation protocol</h2><p>MPC on the identified model beside the "
        "student (seed 0) and the sim experts, on the 12-goal step reference and its skew-sine version, "
        "on the model and on the twin.</p><table>" + head + "".join(rows) + "</table>"
    )


def _evaluation(evaluation: dict) -> dict:
    """The fields of an evaluation the captions use."""
    return {k: evaluation[k] for k in ("index", "step", "score_mm", "return") if k in evaluation}


def _sim_expert_summary(run: dict) -> dict:
    """The sim expert's training (first, last and best evaluation) and the best policy's rollouts."""
    evaluations = run["evaluations"]
    return {
        "evaluations": len(evaluations),
        "first_evaluation": _evaluation(evaluations[0]),
        "last_evaluation": _evaluation(evaluations[-1]),
        "best_evaluation": _evaluation(run.get("best_evaluation", {})),
        "rollouts": {
            name: {k: v for k, v in metrics.items() if k != "plot"}
            for name, metrics in run["rollouts"].items()
        },
    }


def _embed(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def build_report(folder: Path) -> dict:
    """Write report.html and summary.json into ``folder``; returns the summary."""
    folder = Path(folder)
    summary = summarise(folder)
    parts = [
        "<!doctype html><meta charset='utf-8'><title>tdcr report</title>",
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}figure{margin:2em 0}"
        "img{max-width:100%}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px}</style>",
        f"<h1>tdcr pipeline report</h1><p>Folder: {html.escape(str(folder))}</p>",
    ]
    missing = []
    for figure in figures(summary):
        path = folder / figure.file
        if not path.exists():
            missing.append(figure.file)
            continue
        parts.append(
            f"<figure><img src='{_embed(path)}' alt='{html.escape(figure.title)}'><figcaption><b>Fig. "
            f"{figure.thesis_id}: {html.escape(figure.title)}.</b> "
            f"Thesis: {html.escape(figure.thesis or '—')}. "
            f"Ours: {html.escape(figure.ours or '—')}.</figcaption></figure>"
        )
    if summary.get("controllers"):
        parts.append(controller_table(summary["controllers"]))
    parts.append("<h2>Summary</h2><pre>" + html.escape(json.dumps(summary, indent=2)) + "</pre>")
    write_text_atomic(folder / "report.html", "\n".join(parts))
    write_json_atomic(folder / "summary.json", {**summary, "missing_figures": missing})
    return {**summary, "missing_figures": missing}
