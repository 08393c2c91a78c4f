"""Build ``DIR/report.html`` (images embedded) and ``DIR/summary.json`` from a pipeline folder.

Every thesis figure the pipeline regenerates gets a caption that puts the thesis's claim
and our measurement side by side; the numbers come from the stages' JSON files.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tdcr.io import write_json_atomic, write_text_atomic


def _load(folder: Path, relative: str) -> dict:
    path = folder / relative
    return json.loads(path.read_text()) if path.exists() else {}


def _fmt(value: Any, digits: int = 1) -> str:
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


@dataclass
class Figure:
    thesis_id: str
    file: str
    title: str
    thesis: str
    ours: str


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
            "cross_correlation_peak_samples": characterisation["cross_correlation"][
                "peak_lag_A_to_x_samples"
            ],
            "step_overshoot_percent": characterisation["step_response"]["overshoot_percent"],
            "hysteresis_loop_area_mm2": characterisation["hysteresis"]["loop_area_with_friction_mm2"],
            "creep_rest_shift_mm": characterisation["creep"]["rest_shift_creep_only_mm"],
            "invalid_fraction": characterisation["dropouts"]["invalid_fraction"],
        }
    if correlation:
        summary["analysis"] = {"peak_lag_samples": correlation["peak_lag_samples"]}
    if validation:
        summary["narx"] = {
            key: validation[key]
            for key in (
                "free_run_rmse_mm",
                "free_run_max_error_percent_of_range",
                "free_run_mean_error_mm",
                "one_step_rmse_mm",
            )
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
    return summary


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


def figures(summary: dict) -> list[Figure]:
    """The figures with captions: thesis claim vs ours."""
    plant = summary.get("plant", {})
    narx = summary.get("narx", {})
    sc = summary.get("sample_complexity", {})
    local = summary.get("local", {}).get("arms", {}).get("random", {})
    global_ = summary.get("global", {}).get("arms", {}).get("random", {})
    max_pct = narx.get("free_run_max_error_percent_of_range", {})
    overshoot = narx.get("step_overshoot_percent", {})
    peak_lag = summary.get("analysis", {}).get("peak_lag_samples", {}).get("A_to_x", "?")
    verdicts = _verdict_line(sc)
    beyond_verdicts = _verdict_line(summary.get("beyond", {}))
    global_arms = summary.get("global", {}).get("arms", {})
    shaped = global_arms.get("shaped", {})
    zero_shot = summary.get("sim_experts_zero_shot_on_plant", {})
    expert = summary.get("sim_expert", {})
    expert_rollouts = expert.get("rollouts", {})
    local_shown = summary.get("local", {}).get("shown_rollouts", {}).get("random", {})
    return [
        Figure(
            "3.8",
            "sysid/correlation.png",
            "Auto- and cross-correlation",
            "cross-correlation of tendon and tip peaks at 11 samples",
            f"peak at {peak_lag} samples (A→x)",
        ),
        Figure(
            "3.10",
            "experts/points.png",
            "Target points: model steady states over the plant's",
            "9 points from a 3×3 grid of steps, away from the workspace edge",
            f"{summary.get('experts', {}).get('trajectories', '?')} trajectories between 9 points",
        ),
        Figure(
            "4.1",
            "plant/creep.png",
            "Hysteresis: rest positions before/after 1 h in a bent pose",
            "the mean rest position shifts after the hold",
            f"shift {_fmt(plant.get('creep_rest_shift_mm', float('nan')), 2)} mm (creep only)",
        ),
        Figure(
            "4.2",
            "sysid/identification.repaired_reconstruction.png",
            "Gap repair check",
            "reconstruction error grows with the number of missing samples",
            "see box plot (mm per gap length)",
        ),
        Figure(
            "4.3",
            "sysid/validation.png",
            "NARX free run on the validation run",
            "multi-step error below 20 % of each coordinate's range, mean ≈ 0",
            "max " + ", ".join(f"{a} {_fmt(max_pct.get(a, float('nan')))} %" for a in "xyz"),
        ),
        Figure(
            "4.4",
            "sysid/step_response.png",
            "Step response: plant vs model",
            "the model is more damped than the robot",
            f"overshoot plant {_fmt(overshoot.get('plant', float('nan')))} %, model "
            f"{_fmt(overshoot.get('model', float('nan')))} %",
        ),
        Figure(
            "4.5",
            "experts/trajectories.png",
            "Three expert trajectories of one pair",
            "the diversity term yields distinct trajectories",
            "see costs in the legend",
        ),
        Figure(
            "4.6",
            "robustness/expert_open_loop.png",
            "Expert trajectory open loop on the plant, 5×",
            "optimiser trajectories are less robust",
            "spread in the title",
        ),
        Figure(
            "4.7",
            "robustness/sim_expert_open_loop.png",
            "Sim-expert trajectory open loop on the plant, 5×",
            "RL expert trajectories are more robust",
            "spread in the title",
        ),
        Figure(
            "4.8",
            "clone/student_plant.png",
            "Student (behaviour cloning) on the plant",
            "the student moves toward the goals but with offsets",
            "metrics in the title",
        ),
        Figure(
            "4.9",
            "sim_expert/rollout_plant.png",
            "Sim expert (global, trained on the model) on the plant",
            "the simulated expert oscillates on the setup (the model is too damped)",
            "metrics in the title",
        ),
        Figure(
            "4.10",
            "sim_expert/training.png",
            "Sim expert: evaluation during training",
            "§3.5.2, §4.4.1: the global policy's performance over one training session in simulation (100 "
            "evaluations on the 12-goal validation trajectory); the evaluation with the highest return "
            "gives the policy of figs. 4.11 and 4.12",
            _training_line(expert),
        ),
        Figure(
            "4.11",
            "sim_expert/rollout_step.png",
            "Sim expert (best policy) on the 12-goal step reference (model)",
            "§4.4.1, §5.1.4: the rollout with the highest return on the validation trajectory; the "
            'reference "can be seen to be tracked well, although there are some places where the agent '
            'has a small steady-state error"',
            _best_rollout_line(expert, expert_rollouts.get("step"), "overshoot_mm", "overshoot"),
        ),
        Figure(
            "4.12",
            "sim_expert/rollout_skew.png",
            "Sim expert (best policy) on the skew-sine reference (model)",
            '§4.4.1, §5.1.4: the same best policy on the skew-sine reference: x and z "track the '
            'reference trajectory well, albeit with small errors and sometimes oscillatory behaviour"; '
            "y deviates around 10 s and 20 s",
            _best_rollout_line(expert, expert_rollouts.get("skew"), "oscillation_index_mm_s", "oscillation"),
        ),
        Figure(
            "4.13",
            "study/learning_curves.png",
            "Sample complexity over seeds",
            "§4.4.2, §5.1.4: neither warm start helped; the sim expert increased the sample complexity, "
            "the student had little effect (one run each)",
            verdicts or "see study.json",
        ),
        Figure(
            "4.14",
            "study/last_rollouts.png",
            "Last rollouts of each arm (seed 0)",
            '§4.4.2, §5.1.4: after 300 episodes the policy from the sim expert "is poorest and shows '
            'oscillatory behaviour"; the random one reaches the goal but "fluctuates heavily"; the '
            "student's barely moves and settles away from the goal in y and z",
            _shown_line(sc, "final_rollout"),
        ),
        Figure(
            "4.15",
            "local/learning_curves.png",
            "Local policy from scratch on the plant",
            '§4.4.3, §5.1.4: from scratch, 500 episodes: "a steady state error of less than 5 mm"',
            f"final {_fmt(local.get('final_error_mm_mean', float('nan')), 2)} mm",
        ),
        Figure(
            "4.16",
            "local/best_rollouts.png",
            "Local policy from scratch: rollout of the best evaluated policy",
            "§4.4.3, §5.1.4: the best rollout after 500 episodes from scratch reaches the goal with "
            '"a steady state error of less than 5 mm"',
            _local_best_line(local_shown),
        ),
        Figure(
            "4.17",
            "global/trials/random-seed0/final_rollout.png",
            "Global policy on the plant, skew-sine reference",
            '§4.4.3, §5.1.4: "able to follow the reference with moderate success, generally following '
            'the reference position, but oscillating heavily"',
            f"final RMS {_fmt(global_.get('final_error_mm_mean', float('nan')))} mm",
        ),
        Figure(
            "4.17+",
            "global/trials/shaped-seed0/final_rollout.png",
            "Global policy with reward shaping (motion and action-change penalties), skew-sine reference",
            '§6.1 (future work): penalise overshoot and oscillation "by punishing the agent for motion '
            'or actuator action"',
            "last rollout " + ", ".join(_tracking(arm, values) for arm, values in global_arms.items())
            if shaped
            else "",
        ),
        Figure(
            "beyond",
            "beyond/learning_curves.png",
            "Warm starts beyond the thesis, all arms on the plant",
            '§6.1: "the sample complexity is not reduced using the different methods of '
            'initialisation" (the actor alone, from the student or the sim expert), though "the idea '
            'behind these methods is shown to work in literature"; these arms were not tried',
            beyond_verdicts or "see beyond/study.json",
        ),
        Figure(
            "beyond",
            "robust_sim_expert/rollout_plant.png",
            "Robust sim expert (NARX ensemble, random delay and gain) zero-shot on the plant",
            '§5.1.3: the sim expert "is more robust to modelling errors", but "due to the identified '
            "system having a larger damping than the physical system, the learned actions lead to "
            'oscillation around the goal position" on the setup (fig. 4.9); a robust expert was not tried',
            "; ".join(
                f"{name}: RMS {_fmt(m.get('rms_error_mm', float('nan')))} mm, oscillation "
                f"{_fmt(m.get('oscillation_index_mm_s', float('nan')))} mm/s"
                for name, m in zero_shot.items()
            ),
        ),
        Figure(
            "B.1",
            "sysid/validation_errors.png",
            "Free-run errors through the validation run",
            "App. B, §5.1.2: the maximum multi-step prediction error is \"below 20% of the coordinate's "
            'range", largest when changing direction near the edges of the workspace',
            "RMSE "
            + ", ".join(
                f"{a} {_fmt(narx.get('free_run_rmse_mm', {}).get(a, float('nan')), 2)} mm" for a in "xyz"
            )
            + "; max "
            + ", ".join(f"{a} {_fmt(max_pct.get(a, float('nan')))} %" for a in "xyz")
            + " of the range",
        ),
        Figure(
            "twin",
            "plant/hysteresis_loop.png",
            "Twin fidelity: stiction loop",
            "stiction in the spacer holes",
            f"loop area {_fmt(plant.get('hysteresis_loop_area_mm2', float('nan')), 0)} mm²",
        ),
        Figure(
            "twin",
            "plant/dropouts.png",
            "Twin fidelity: tracker dropouts",
            "invalid readings at high acceleration",
            f"{_fmt(100 * plant.get('invalid_fraction', float('nan')))} % invalid",
        ),
    ]


def _training_line(expert: dict) -> str:
    """Fig. 4.10: first, last and best evaluation of the sim expert's training."""
    if not expert:
        return ""
    first, last, best = expert["first_evaluation"], expert["last_evaluation"], expert["best_evaluation"]
    line = (
        f"{expert['evaluations']} evaluations, RMS error on the step reference {_fmt(first['score_mm'])} mm "
        f"at step {first['step']}, {_fmt(last['score_mm'])} mm at step {last['step']}"
    )
    if best:
        line += (
            f"; the sim expert is the best by validation, evaluation {best['index'] + 1} "
            f"(step {best['step']}, {_fmt(best['score_mm'])} mm)"
        )
    return line


def _best_rollout_line(expert: dict, metrics: dict | None, key: str, name: str) -> str:
    """Figs. 4.11, 4.12: which evaluation the best policy came from and its rollout's metrics."""
    if not metrics:
        return ""
    best = expert.get("best_evaluation", {})
    origin = f"best policy (evaluation {best['index'] + 1}, step {best['step']})" if best else "policy"
    unit = "mm/s" if key.endswith("mm_s") else "mm"
    return (
        f"{origin}: RMS {_fmt(metrics['rms_error_mm'])} mm, steady state "
        f"{_fmt(metrics['steady_state_error_mm'])} mm, {name} {_fmt(metrics[key])} {unit}"
    )


def _shown_line(study: dict, which: str) -> str:
    """Fig. 4.14: each arm's rollout shown (seed 0): steady-state error and oscillation."""
    shown = study.get("shown_rollouts", {})
    return "; ".join(
        f"{arm}: steady state {_fmt(r[which]['steady_state_error_mm'])} mm, oscillation "
        f"{_fmt(r[which]['oscillation_index_mm_s'])} mm/s"
        for arm, r in shown.items()
        if which in r
    )


def _local_best_line(shown: dict) -> str:
    """Fig. 4.16: the best evaluated local policy's rollout and where it came from."""
    if "best_rollout" not in shown:
        return ""
    best, rollout = shown["best_evaluation"], shown["best_rollout"]
    return (
        f"best policy (evaluation {best['index'] + 1}, step {best['step']}): steady state "
        f"{_fmt(rollout['steady_state_error_mm'])} mm, oscillation "
        f"{_fmt(rollout['oscillation_index_mm_s'])} mm/s; last policy "
        f"{_fmt(shown['final_rollout']['steady_state_error_mm'])} mm"
    )


def _tracking(arm: str, figures: dict) -> str:
    rms = figures.get("last_rollout_rms_error_mm_mean", float("nan"))
    oscillation = figures.get("last_rollout_oscillation_index_mm_s_mean", float("nan"))
    return f"{arm}: RMS {_fmt(rms)} mm, oscillation {_fmt(oscillation)} mm/s"


def _verdict_line(study: dict) -> str:
    """The budget, then one verdict per arm against random: verdict, factor, AUC p-value."""
    if not study.get("verdicts"):
        return ""
    seeds = max((arm.get("seeds", 0) for arm in study.get("arms", {}).values()), default=0)
    return f"{study.get('budget_steps')} plant steps × {seeds} seeds: " + "; ".join(
        f"{arm}: {v['sample_complexity']}"
        + (f" ({v['undecided_because']})" if v.get("undecided_because") else "")
        + (
            f", {_fmt(v['fewer_steps_factor'])}× fewer steps"
            if v.get("fewer_steps_factor") is not None
            else ""
        )
        + f" (AUC p = {_fmt(v['auc_lower_than_random_p'], 3)})"
        for arm, v in study.get("verdicts", {}).items()
    )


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
    parts.append("<h2>Summary</h2><pre>" + html.escape(json.dumps(summary, indent=2)) + "</pre>")
    write_text_atomic(folder / "report.html", "\n".join(parts))
    write_json_atomic(folder / "summary.json", {**summary, "missing_figures": missing})
    return {**summary, "missing_figures": missing}
