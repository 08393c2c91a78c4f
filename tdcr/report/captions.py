"""The captions' sentences: numbers of the summary formatted as the report shows them."""

from __future__ import annotations

from typing import Any


def fmt(value: Any, digits: int = 1) -> str:
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def training_line(expert: dict) -> str:
    """Fig. 4.10: first, last and best evaluation of the sim expert's training."""
    if not expert:
        return ""
    first, last, best = expert["first_evaluation"], expert["last_evaluation"], expert["best_evaluation"]
    line = (
        f"{expert['evaluations']} evaluations, RMS error on the step reference {fmt(first['score_mm'])} mm "
        f"at step {first['step']}, {fmt(last['score_mm'])} mm at step {last['step']}"
    )
    if best:
        line += (
            f"; the sim expert is the best by validation, evaluation {best['index'] + 1} "
            f"(step {best['step']}, {fmt(best['score_mm'])} mm)"
        )
    return line


def best_rollout_line(expert: dict, metrics: dict | None, key: str, name: str) -> str:
    """Figs. 4.11, 4.12: which evaluation the best policy came from and its rollout's metrics."""
    if not metrics:
        return ""
    best = expert.get("best_evaluation", {})
    origin = f"best policy (evaluation {best['index'] + 1}, step {best['step']})" if best else "policy"
    unit = "mm/s" if key.endswith("mm_s") else "mm"
    return (
        f"{origin}: RMS {fmt(metrics['rms_error_mm'])} mm, steady state "
        f"{fmt(metrics['steady_state_error_mm'])} mm, {name} {fmt(metrics[key])} {unit}"
    )


def shown_line(study: dict, which: str) -> str:
    """Fig. 4.14: each arm's rollout shown (seed 0): steady-state error and oscillation."""
    shown = study.get("shown_rollouts", {})
    return "; ".join(
        f"{arm}: steady state {fmt(r[which]['steady_state_error_mm'])} mm, oscillation "
        f"{fmt(r[which]['oscillation_index_mm_s'])} mm/s"
        for arm, r in shown.items()
        if which in r
    )


def local_best_line(shown: dict) -> str:
    """Fig. 4.16: the best evaluated local policy's rollout and where it came from."""
    if "best_rollout" not in shown:
        return ""
    best, rollout = shown["best_evaluation"], shown["best_rollout"]
    return (
        f"best policy (evaluation {best['index'] + 1}, step {best['step']}): steady state "
        f"{fmt(rollout['steady_state_error_mm'])} mm, oscillation "
        f"{fmt(rollout['oscillation_index_mm_s'])} mm/s; last policy "
        f"{fmt(shown['final_rollout']['steady_state_error_mm'])} mm"
    )


def tracking(arm: str, figures: dict) -> str:
    rms = figures.get("last_rollout_rms_error_mm_mean", float("nan"))
    oscillation = figures.get("last_rollout_oscillation_index_mm_s_mean", float("nan"))
    return f"{arm}: RMS {fmt(rms)} mm, oscillation {fmt(oscillation)} mm/s"


def verdict_line(study: dict) -> str:
    """The budget, then one verdict per arm against random: verdict, factor, AUC p-value."""
    if not study.get("verdicts"):
        return ""
    seeds = max((arm.get("seeds", 0) for arm in study.get("arms", {}).values()), default=0)
    return f"{study.get('budget_steps')} plant steps × {seeds} seeds: " + "; ".join(
        f"{arm}: {v['sample_complexity']}"
        + (f" ({v['undecided_because']})" if v.get("undecided_because") else "")
        + (
            f", {fmt(v['fewer_steps_factor'])}× fewer steps"
            if v.get("fewer_steps_factor") is not None
            else ""
        )
        + f" (AUC p = {fmt(v['auc_lower_than_random_p'], 3)})"
        for arm, v in study.get("verdicts", {}).items()
    )


CONTROLLER_METRICS = (
    "steady_state_error_mm",
    "rms_error_mm",
    "oscillation_index_mm_s",
    "overshoot_mm",
    "compute_median_ms",
    "compute_p99_ms",
)
"""What the report keeps of each controller's protocol run (``mpc/mpc.json``)."""


def controller_line(name: str, metrics: dict) -> str:
    """One controller's run: steady state, RMS, oscillation and compute per step."""
    return (
        f"{name}: steady state {fmt(metrics['steady_state_error_mm'])} mm, RMS "
        f"{fmt(metrics['rms_error_mm'])} mm, oscillation {fmt(metrics['oscillation_index_mm_s'])} mm/s, "
        f"{fmt(metrics['compute_median_ms'], 2)} / {fmt(metrics['compute_p99_ms'], 2)} ms per step "
        "(median / p99)"
    )


def controllers_line(controllers: dict, backend: str, reference: str) -> str:
    """Every controller (MPC first) on one backend and reference, as :func:`controller_line`."""
    return "; ".join(
        controller_line("MPC" if name == "mpc" else name, runs[backend][reference])
        for name, runs in controllers.items()
        if reference in runs.get(backend, {})
    )


def calibration_line(calibration: dict) -> str:
    """Free-run RMSE of the starting and calibrated twins and the NARX model on the validation
    run, and whether the self-check (on a twin) recovered it."""
    validation = calibration.get("validation", {})
    parts = []
    for key, label in (
        ("starting_twin_rmse_mm", "starting twin"),
        ("calibrated_twin_rmse_mm", "calibrated twin"),
        ("narx_rmse_mm", "NARX"),
    ):
        if key in validation:
            parts.append(
                f"{label} RMSE " + ", ".join(f"{a} {fmt(v, 2)}" for a, v in validation[key].items()) + " mm"
            )
    if "self_check" in calibration:
        parts.append("self-check " + ("met" if calibration["self_check"]["met"] else "missed"))
    return "; ".join(parts) or "—"


def identification_length_line(rows: list[dict]) -> str:
    """MPC's local steady-state error and skew-sine RMS on the plant per identification length
    (mean over seeds), and the lengths where every seed met issue 28's targets."""
    if not rows:
        return "—"
    parts = [
        f"{row['length']} {row['excitation']}: local "
        f"{fmt(row['mpc_local_steady_state_error_mm']['mean'], 2)} mm, "
        f"skew RMS {fmt(row['mpc_skew_rms_error_mm']['mean'], 2)} mm"
        for row in rows
        if "mpc_local_steady_state_error_mm" in row  # not a length whose every cell the plant stopped
    ]
    met = [
        f"{row['length']} {row['excitation']}"
        for row in rows
        if row["seeds"] and row.get("seeds_meeting_targets") == row["seeds"] and not row.get("failed")
    ]
    bound = rows[-1]["lag_bound_rms_mm"]
    return (
        "; ".join(parts)
        + f" (lag bound {fmt(bound, 2)} mm); every seed within local ≤ 1 mm and skew ≤ lag bound + 0.7 mm: "
        + (", ".join(met) or "none")
    )
