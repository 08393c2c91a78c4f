"""The report's figures and their captions: the thesis's claim beside our measurement.

:func:`figures` lists every figure the pipeline regenerates, each with the file it shows
and a caption whose numbers come from the summary (:func:`tdcr.report.build.summarise`).
"""

from __future__ import annotations

from dataclasses import dataclass

from tdcr.report.captions import (
    best_rollout_line,
    calibration_line,
    controllers_line,
    fmt,
    identification_length_line,
    local_best_line,
    shown_line,
    tracking,
    training_line,
    verdict_line,
)


@dataclass
class Figure:
    thesis_id: str
    file: str
    title: str
    thesis: str
    ours: str


def figures(summary: dict) -> list[Figure]:
    """The figures with captions: thesis claim vs ours."""
    plant = summary.get("plant", {})
    narx = summary.get("narx", {})
    sc = summary.get("sample_complexity", {})
    local = summary.get("local", {}).get("arms", {}).get("random", {})
    global_ = summary.get("global", {}).get("arms", {}).get("random", {})
    max_pct = narx.get("free_run_max_error_percent_of_range", {})
    overshoot = narx.get("step_overshoot_percent", {})
    analysis = summary.get("analysis", {})
    peak_lag = analysis.get("plant_lag_samples", "?")
    peak_pair = analysis.get("plant_lag_pair", "?").replace("_to_", "→")
    verdicts = verdict_line(sc)
    beyond_verdicts = verdict_line(summary.get("beyond", {}))
    global_arms = summary.get("global", {}).get("arms", {})
    shaped = global_arms.get("shaped", {})
    zero_shot = summary.get("sim_experts_zero_shot_on_plant", {})
    expert = summary.get("sim_expert", {})
    expert_rollouts = expert.get("rollouts", {})
    local_shown = summary.get("local", {}).get("shown_rollouts", {}).get("random", {})
    controllers = summary.get("controllers", {})
    mpc_twin = controllers.get("mpc", {}).get("plant", {}).get("step", {})
    return [
        Figure(
            "3.8",
            "sysid/correlation.png",
            "Auto- and cross-correlation",
            "cross-correlation of tendon and tip peaks at 11 samples",
            f"peak at {peak_lag} samples ({peak_pair})",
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
            f"shift {fmt(plant.get('creep_rest_shift_mm', float('nan')), 2)} mm (creep only)",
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
            "max " + ", ".join(f"{a} {fmt(v)} %" for a, v in max_pct.items()),
        ),
        Figure(
            "4.4",
            "sysid/step_response.png",
            "Step response: plant vs model",
            "the model is more damped than the robot",
            f"overshoot plant {fmt(overshoot.get('plant', float('nan')))} %, model "
            f"{fmt(overshoot.get('model', float('nan')))} %",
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
            "4.8/4.9+",
            "mpc/mpc_plant_step.png",
            "MPC on the identified model, on the plant (12-goal step reference)",
            "§4.3, figs. 4.8 and 4.9: on the setup the student moves toward the goals with offsets and the "
            "sim expert oscillates (the model is too damped); the thesis has no model-based closed-loop "
            "baseline to hold them against",
            controllers_line(controllers, "plant", "step"),
        ),
        Figure(
            "4.8/4.9+",
            "mpc/mpc_plant_skew.png",
            "MPC on the identified model, on the plant (skew-sine reference)",
            '§4.4.3: the global policy on the setup "generally following the reference position, but '
            'oscillating heavily" (fig. 4.17); the same reference for MPC and the learned controllers',
            controllers_line(controllers, "plant", "skew"),
        ),
        Figure(
            "4.10",
            "sim_expert/training.png",
            "Sim expert: evaluation during training",
            "§3.5.2, §4.4.1: the global policy's performance over one training session in simulation (100 "
            "evaluations on the 12-goal validation trajectory); the evaluation with the highest return "
            "gives the policy of figs. 4.11 and 4.12",
            training_line(expert),
        ),
        Figure(
            "4.11",
            "sim_expert/rollout_step.png",
            "Sim expert (best policy) on the 12-goal step reference (model)",
            "§4.4.1, §5.1.4: the rollout with the highest return on the validation trajectory; the "
            'reference "can be seen to be tracked well, although there are some places where the agent '
            'has a small steady-state error"',
            best_rollout_line(expert, expert_rollouts.get("step"), "overshoot_mm", "overshoot"),
        ),
        Figure(
            "4.12",
            "sim_expert/rollout_skew.png",
            "Sim expert (best policy) on the skew-sine reference (model)",
            '§4.4.1, §5.1.4: the same best policy on the skew-sine reference: x and z "track the '
            'reference trajectory well, albeit with small errors and sometimes oscillatory behaviour"; '
            "y deviates around 10 s and 20 s",
            best_rollout_line(expert, expert_rollouts.get("skew"), "oscillation_index_mm_s", "oscillation"),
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
            shown_line(sc, "final_rollout"),
        ),
        Figure(
            "4.15",
            "local/learning_curves.png",
            "Local policy from scratch on the plant",
            '§4.4.3, §5.1.4: from scratch, 500 episodes: "a steady state error of less than 5 mm"',
            f"final {fmt(local.get('final_error_mm_mean', float('nan')), 2)} mm",
        ),
        Figure(
            "4.16",
            "local/best_rollouts.png",
            "Local policy from scratch: rollout of the best evaluated policy",
            "§4.4.3, §5.1.4: the best rollout after 500 episodes from scratch reaches the goal with "
            '"a steady state error of less than 5 mm"',
            local_best_line(local_shown),
        ),
        Figure(
            "4.17",
            "global/trials/random-seed0/final_rollout.png",
            "Global policy on the plant, skew-sine reference",
            '§4.4.3, §5.1.4: "able to follow the reference with moderate success, generally following '
            'the reference position, but oscillating heavily"',
            f"final RMS {fmt(global_.get('final_error_mm_mean', float('nan')))} mm",
        ),
        Figure(
            "4.17+",
            "global/trials/shaped-seed0/final_rollout.png",
            "Global policy with reward shaping (motion and action-change penalties), skew-sine reference",
            '§6.1 (future work): penalise overshoot and oscillation "by punishing the agent for motion '
            'or actuator action"',
            "last rollout " + ", ".join(tracking(arm, values) for arm, values in global_arms.items())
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
            "; ".join(
                part
                for part in (
                    beyond_verdicts or "see beyond/study.json",
                    mpc_twin
                    and "the model-based baseline, MPC on the plant's 12-goal step reference: steady "
                    f"state {fmt(mpc_twin['steady_state_error_mm'])} mm",
                )
                if part
            ),
        ),
        Figure(
            "beyond",
            "robust_sim_expert/rollout_plant.png",
            "Robust sim expert (NARX ensemble, random delay and gain) zero-shot on the plant",
            '§5.1.3: the sim expert "is more robust to modelling errors", but "due to the identified '
            "system having a larger damping than the physical system, the learned actions lead to "
            'oscillation around the goal position" on the setup (fig. 4.9); a robust expert was not tried',
            "; ".join(
                f"{name}: RMS {fmt(m.get('rms_error_mm', float('nan')))} mm, oscillation "
                f"{fmt(m.get('oscillation_index_mm_s', float('nan')))} mm/s"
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
                f"{a} {fmt(v, 2)} {narx.get('units', {}).get(a, '')}".rstrip()
                for a, v in narx.get("free_run_rmse_mm", {}).items()
            )
            + "; max "
            + ", ".join(f"{a} {fmt(v)} %" for a, v in max_pct.items())
            + " of the range",
        ),
        Figure(
            "twin",
            "calibration/twin.calibration.png",
            "The twin calibrated from the identification run, replaying the validation run",
            "not in the thesis (it has no twin of its bench)",
            calibration_line(summary.get("calibration", {})),
        ),
        Figure(
            "samples",
            "identification_length/total_samples.png",
            "Controller error against total plant samples (identification + learning)",
            "36,000 identification + 60,000 SAC samples to stay below 5 mm on the local task (fig. 4.13)",
            identification_length_line(summary.get("identification_length", {}).get("rows", [])),
        ),
        Figure(
            "twin",
            "plant/hysteresis_loop.png",
            "Twin fidelity: stiction loop",
            "stiction in the spacer holes",
            f"loop area {fmt(plant.get('hysteresis_loop_area_mm2', float('nan')), 0)} mm²",
        ),
        Figure(
            "twin",
            "plant/dropouts.png",
            "Twin fidelity: tracker dropouts",
            "invalid readings at high acceleration",
            f"{fmt(100 * plant.get('invalid_fraction', float('nan')))} % invalid",
        ),
    ]
