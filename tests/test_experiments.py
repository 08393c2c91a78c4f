"""Study statistics, trials (local pool and Ray), and the pipeline end to end on a tiny profile."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tdcr.cli import main
from tdcr.control.controller_file import load_mpc_controller
from tdcr.errors import TdcrError
from tdcr.experiments.length_cells import LengthStudyConfig
from tdcr.experiments.pipeline import PROFILES, STAGES, fingerprint, run_pipeline
from tdcr.experiments.profiles import samples_for_paths
from tdcr.experiments.runner import Context, run_stages
from tdcr.experiments.statistics import (
    ArmSummary,
    area_under_curve,
    bootstrap_ci,
    steps_to_threshold,
    verdicts,
)
from tdcr.experiments.study import StudyConfig, run_study
from tdcr.experiments.sysid_stages import IDENTIFICATION_STAGES, SELF_CHECK_START, ensemble_stage
from tdcr.experiments.trials import run_trials
from tdcr.experts.trajectories import ExpertConfig
from tdcr.plant import TwinConfig
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import read_recording
from tdcr.sysid.synthetic import linear_narx


def evaluations(scores, steps=(0, 200, 400, 600)):
    return [{"step": s, "score_mm": v} for s, v in zip(steps, scores, strict=True)]


def test_steps_to_threshold_and_area_under_the_curve():
    run = evaluations([20.0, 8.0, 4.0, 2.0])
    assert steps_to_threshold(run, 5.0) == 400
    assert steps_to_threshold(run, 1.0) == float("inf")
    washed_out = evaluations([3.0, 40.0, 4.0, 2.0])  # a warm start lost, then relearned
    assert steps_to_threshold(washed_out, 5.0) == 400
    # Trapezoids: (20+8)/2 + (8+4)/2 + (4+2)/2 = 23 per 200 steps, over 600 steps → 23/3.
    assert area_under_curve(run) == pytest.approx(23 / 3)


def test_bootstrap_ci_brackets_the_statistic_and_collapses_for_constants():
    rng = np.random.default_rng(0)
    assert bootstrap_ci(np.full(5, 3.0), np.mean, rng) == (3.0, 3.0)
    values = rng.normal(10, 1, 50)
    low, high = bootstrap_ci(values, np.mean, rng)
    assert low < values.mean() < high
    assert high - low == pytest.approx(2 * 1.96 / np.sqrt(50), rel=0.3)


def arm(name, to_threshold, auc):
    n = len(to_threshold)
    return ArmSummary(
        name,
        np.array([0, 600]),
        np.ones((n, 2)),
        np.array(to_threshold, dtype=float),
        np.array(auc, dtype=float),
        np.ones(n),
        0.005,
        [],
    )


def test_verdicts_need_non_overlapping_intervals():
    rng = np.random.default_rng(0)
    arms = {
        "random": arm("random", [4000, 5000, 4600, 5200, 4400], [9, 10, 11, 10, 9]),
        "fast": arm("fast", [400, 600, 200, 400, 600], [2, 3, 2, 3, 2]),
        "same": arm("same", [4200, 5400, 4000, 5000, 4800], [10, 9, 11, 10, 10]),
    }
    figures = {name: a.metrics(rng, 6000) for name, a in arms.items()}
    result = verdicts(arms, figures)
    assert result["fast"]["sample_complexity"] == "reduced"
    assert result["fast"]["auc_lower_than_random_p"] < 0.01
    assert result["same"]["sample_complexity"] == "no evidence"


def test_budgets_too_small_to_decide_give_no_verdict():
    rng = np.random.default_rng(0)
    # the quick profile: 1,000 steps × 2 seeds, random never below 5 mm, the warm start from step 0
    quick = {"random": arm("random", [np.inf, np.inf], [30, 31]), "warm": arm("warm", [0, 0], [4, 5])}
    result = verdicts(quick, {name: a.metrics(rng, 1000) for name, a in quick.items()})["warm"]
    assert result["sample_complexity"] == "budget too small to decide"
    assert result["undecided_because"] == "2 seeds, a verdict needs at least 3"
    assert result["fewer_steps_factor"] is None
    assert result["auc_lower_than_random_p"] == pytest.approx(1 / 6)  # the smallest p for 2 + 2 seeds
    # enough seeds, but random's own steps to the threshold are not measured within the budget
    censored = {
        "random": arm("random", [np.inf, 5000, np.inf, np.inf, 4000], [30] * 5),
        "warm": arm("warm", [0, 200, 0, 0, 400], [4] * 5),
    }
    result = verdicts(censored, {name: a.metrics(rng, 6000) for name, a in censored.items()})["warm"]
    assert result["sample_complexity"] == "budget too small to decide"
    assert result["undecided_because"].startswith("random's steps to the threshold not measured")
    # three seeds, random measured: a verdict
    decided = {
        "random": arm("random", [4000, 4400, 4200], [9, 10, 11]),
        "warm": arm("warm", [200, 400, 200], [2, 3, 2]),
    }
    result = verdicts(decided, {name: a.metrics(rng, 6000) for name, a in decided.items()})["warm"]
    assert result["sample_complexity"] == "reduced"
    assert result["fewer_steps_factor"] == pytest.approx(4200 / 200)
    assert "undecided_because" not in result


def test_never_reaching_the_threshold_is_reported_as_beyond_the_budget():
    figures = arm("slow", [float("inf")] * 3, [9, 9, 9]).metrics(np.random.default_rng(0), 6000)
    assert figures["steps_to_threshold_median"] == "> 6000"
    assert figures["seeds_reaching_threshold"] == 0


@pytest.fixture
def tiny_study(tmp_path):
    model = tmp_path / "linear.npz"
    linear_narx().save(model)
    spec = RunSpec(backend="model", model_path=str(model), task="local", goal_mm=(35.0, -17.5, -180.0))
    return StudyConfig(arms={"random": None}, seeds=2, episodes=2, evaluations=2, spec=spec)


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_study_runs_trials_and_a_rerun_skips_them(tmp_path, tiny_study, executor):
    folder = tmp_path / executor
    first = run_study(tiny_study, folder, executor=executor, workers=2, progress=False)
    assert first["arms"]["random"]["seeds"] == 2
    for seed in (0, 1):
        assert (folder / "trials" / f"random-seed{seed}" / "result.json").exists()
    stamp = (folder / "trials" / "random-seed0" / "result.json").stat().st_mtime
    second = run_study(tiny_study, folder, executor=executor, workers=2, progress=False)
    assert (folder / "trials" / "random-seed0" / "result.json").stat().st_mtime == stamp
    assert second["arms"] == first["arms"]


def test_a_study_shows_the_rollout_of_each_arms_best_evaluated_policy(tmp_path, tiny_study):
    folder = tmp_path / "study"
    payload = run_study(replace(tiny_study, seeds=1, evaluations=3), folder, workers=1, progress=False)
    trial = json.loads((folder / "trials" / "random-seed0" / "trial.json").read_text())
    best = max(trial["evaluations"], key=lambda e: e["return"])
    shown = payload["shown_rollouts"]["random"]
    assert shown["best_evaluation"]["step"] == best["step"]
    # the model is deterministic: the best policy's rollout replays its evaluation
    assert shown["best_rollout"]["steady_state_error_mm"] == pytest.approx(best["score_mm"], abs=1e-3)
    assert shown["final_rollout"] == trial["final_rollout"]
    # One seed: the arm's best-policy error is that seed's best rollout's, the CI collapses on it.
    arm = payload["arms"]["random"]
    assert arm["best_policy_error_mm_median"] == trial["best_rollout"]["steady_state_error_mm"]
    assert arm["best_policy_error_mm_ci95"] == [arm["best_policy_error_mm_median"]] * 2
    assert (folder / "best_rollouts.png").exists() and (
        folder / "trials/random-seed0/best_rollout.npz"
    ).exists()


def test_an_interrupted_trial_resumes_from_its_checkpoint_and_ends_as_the_whole_one(tmp_path, tiny_study):
    study = replace(tiny_study, seeds=1, evaluations=3, checkpoint_every=250)
    whole = tmp_path / "whole" / "trials" / "random-seed0"
    run_study(study, tmp_path / "whole", workers=1, progress=False)
    # The interrupted trial: its checkpoint at step 250 of 400, and the CSV rows written after it.
    interrupted = tmp_path / "interrupted" / "trials" / "random-seed0"
    shutil.copytree(whole / "checkpoint", interrupted / "checkpoint")
    for name in ("evaluations.csv", "run.json"):  # what an interrupted run had written
        shutil.copy(whole / name, interrupted / name)
    assert json.loads((interrupted / "checkpoint" / "state.json").read_text())["num_timesteps"] == 250
    record = (interrupted / "run.json").stat().st_ino  # a start rewrites run.json, a resume does not
    run_study(study, tmp_path / "interrupted", workers=1, progress=False)
    assert (interrupted / "run.json").stat().st_ino == record
    finished = [json.loads((folder / "trial.json").read_text()) for folder in (whole, interrupted)]
    assert finished[1]["evaluations"] == finished[0]["evaluations"]
    assert finished[1]["final_rollout"] == finished[0]["final_rollout"]
    assert (interrupted / "evaluations.csv").read_text() == (whole / "evaluations.csv").read_text()


def test_a_rerun_with_other_options_is_refused_naming_the_field_and_keeps_the_trials(tmp_path, tiny_study):
    study = replace(tiny_study, seeds=1)
    run_study(study, tmp_path, workers=1, progress=False)
    trial = tmp_path / "trials" / "random-seed0" / "trial.json"
    stamp = trial.stat().st_mtime
    refused = r"random-seed0/trial_spec\.json: records a trial run with other options.*trial\.trial\.steps "
    with pytest.raises(TdcrError, match=refused):
        run_study(replace(study, episodes=3), tmp_path, workers=1, progress=False)
    assert trial.stat().st_mtime == stamp
    # How often a trial checkpoints does not change its result: not a change.
    run_study(replace(study, checkpoint_every=100), tmp_path, workers=1, progress=False)
    assert trial.stat().st_mtime == stamp


def test_a_field_a_trial_record_lacks_counts_as_its_default_as_for_train_resume(tmp_path, tiny_study):
    """One rule for a config field added to tdcr after a trial started (as ``tdcr train
    --resume``'s, tested in test_cli_options): the record's missing field is its default. A rerun
    with the default is the same trial; with another value it is a change, named."""
    study = replace(tiny_study, seeds=1)
    run_study(study, tmp_path, workers=1, progress=False)
    record_path = tmp_path / "trials" / "random-seed0" / "trial_spec.json"
    older = json.loads(record_path.read_text())  # as written before these fields existed
    del older["trial"]["sac"]["learner"], older["trial"]["warm"]["prior_pull"], older["trial"]["spec"]["grid"]
    record_path.write_text(json.dumps(older))
    stamp = (tmp_path / "trials" / "random-seed0" / "trial.json").stat().st_mtime
    run_study(study, tmp_path, workers=1, progress=False)  # the defaults: nothing reruns
    assert (tmp_path / "trials" / "random-seed0" / "trial.json").stat().st_mtime == stamp
    with pytest.raises(TdcrError, match=r"trial\.trial\.spec\.grid \(run: 3, now: 4\)"):
        run_study(replace(study, spec=replace(study.spec, grid=4)), tmp_path, workers=1, progress=False)


def test_a_rewritten_input_file_is_a_change_the_pipeline_reruns(tmp_path, tiny_study):
    study = replace(tiny_study, seeds=1)
    first = run_study(study, tmp_path, workers=1, progress=False)
    linear_narx(pole=0.5).save(study.spec.model_path)  # an upstream stage rewrote the model
    with pytest.raises(TdcrError, match=r"trial\.files\..*linear\.npz"):
        run_study(study, tmp_path, workers=1, progress=False)
    second = run_study(study, tmp_path, workers=1, progress=False, replace_changed=True)
    # The trial ran again on the new model: a slower pole, another learning curve.
    assert second["curves"]["random"] != first["curves"]["random"]
    recorded = json.loads((tmp_path / "trials" / "random-seed0" / "trial_spec.json").read_text())
    assert (
        recorded["files"][study.spec.model_path]
        == hashlib.sha256(Path(study.spec.model_path).read_bytes()).hexdigest()
    )


def test_finished_trials_are_read_back_not_rerun(tmp_path):
    folder = tmp_path / "done"
    folder.mkdir()
    result = {"arm": "x", "seed": 0, "steps": 200, "wall_seconds": 1.5}
    result["evaluations"] = [{"step": 0, "score_mm": 9.0, "return": -1.0}]
    (folder / "trial.json").write_text(json.dumps(result))
    assert run_trials([{"folder": str(folder), "arm": "x", "seed": 0}], progress=False) == [result]
    # ... and one that is not this trial's result is refused, not summarised
    with pytest.raises(TdcrError, match=r"trial\.json: not the result of trial y-seed0"):
        run_trials([{"folder": str(folder), "arm": "y", "seed": 0}], progress=False)


@pytest.mark.parametrize(
    ("n_commands", "n_outputs", "expected"),
    [(2, 3, 6_000), (1, 1, 1_000), (4, 3, 12_000), (4, 6, 24_000), (6, 9, 54_000)],
)
def test_identification_length_grows_with_the_command_output_paths(n_commands, n_outputs, expected):
    """1,000 samples per command→output path when the endoscope (2 × 3 paths) gets 6,000: a
    single-input single-output system 1,000, two sections 12,000 with the tip sensor alone and
    24,000 with the joint sensor, three sections with two joint sensors 54,000."""
    assert samples_for_paths(6_000, n_commands, n_outputs) == expected


def test_a_robot_without_commands_or_outputs_has_no_identification_length():
    with pytest.raises(TdcrError, match="at least one command and one output, not 0 and 3"):
        samples_for_paths(6_000, 0, 3)


def test_a_length_study_cell_on_two_sections_keeps_its_length():
    """The identification-length study measures the lengths it is given: its cells' profile is
    not scaled per command→output path (the pipeline's is, in :func:`run_pipeline`)."""
    study = LengthStudyConfig(
        lengths=(6_000,), excitations=("square",), seeds=1, twin=TwinConfig.load(TWO_SECTIONS).to_dict()
    )
    assert study.profile(6_000).identification_samples == 6_000


def test_a_profile_for_more_paths_identifies_longer_and_keeps_every_other_budget():
    quick = PROFILES["quick"]
    assert quick.for_robot(2, 3) == quick
    four = quick.for_robot(4, 6)
    assert four.identification_samples == 24_000  # 6,000 × 24 / 6 paths
    assert replace(four, identification_samples=quick.identification_samples) == quick
    # a length the user gives wins over the per-path one, on any robot
    assert quick.for_robot(4, 6, 6_000) == replace(quick, identification_samples=6_000)


def test_the_pipeline_refuses_a_too_short_identification_run_before_writing_anything(tmp_path, capsys):
    """The floor is the fit's (206: each 15 % block > 3 × its delays 1..10), from the API and
    from the command line alike."""
    out = tmp_path / "run"
    with pytest.raises(TdcrError, match=r"205 samples is too short .* give at least 206 samples"):
        run_pipeline(out, PROFILES["quick"], TwinConfig(), 205)
    assert main(["pipeline", "--identification-samples", "99", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: an identification run of 99 samples is too short") and "\n" not in err, err
    assert not out.exists()


def test_fingerprints_follow_the_inputs_a_stage_reads():
    twin = TwinConfig()
    identify = next(s for s in STAGES if s.name == "identify")
    quick = PROFILES["quick"]
    base = fingerprint(identify, quick, twin, 0, {})
    assert (
        fingerprint(identify, replace(quick, study_episodes=99), twin, 0, {}) == base
    )  # not read by identify
    assert fingerprint(identify, replace(quick, br_epochs=99), twin, 0, {}) != base
    assert fingerprint(identify, quick, twin, 0, {"repair": {"fingerprint": "changed"}}) != base
    assert fingerprint(identify, quick, replace(twin, tendon_friction_n=0.1), 0, {}) != base


TINY = replace(
    PROFILES["quick"],
    name="tiny",
    identification_samples=1500,
    validation_samples=400,
    br_epochs=3,
    lm_epochs=1,
    expert_iterations=3,
    clone_epochs=3,
    sim_expert_steps=400,
    sim_expert_evaluations=2,
    seeds=2,
    study_episodes=2,
    study_evaluations=2,
    local_episodes=2,
    global_episodes=2,
    global_evaluations=2,
    beyond_episodes=1,
    mpc_horizon=10,
    mpc_iterations=1,
    calibration_samples=200,
    length_study_lengths=(300,),
)
"""Every stage at a size that checks the plumbing, not the results."""
TWO_SECTIONS = Path(__file__).resolve().parents[1] / "examples" / "two_section.json"


def test_the_ensemble_fits_at_once_are_the_models_fitted_one_after_the_other(tmp_path):
    """The ensemble's two seeded fits give the same weights on two worker processes as on one."""
    twin, weights = TwinConfig(), {}
    run_stages(IDENTIFICATION_STAGES[:2], tmp_path / "one", TINY, twin, log=lambda _: None)
    shutil.copytree(tmp_path / "one", tmp_path / "two")
    for name, workers in (("one", 1), ("two", 2)):
        ensemble_stage(Context(tmp_path / name, TINY, twin, 0, workers=workers))
        weights[name] = {
            model: NarxModel.load(tmp_path / name / "ensemble" / model).weights.flat
            for model in ("model-seed1.npz", "model-multisine.npz")
        }
    for model, flat in weights["one"].items():
        np.testing.assert_array_equal(weights["two"][model], flat)
    assert not np.array_equal(weights["one"]["model-seed1.npz"], weights["one"]["model-multisine.npz"])


@pytest.mark.slow
def test_the_pipeline_runs_every_stage_on_the_two_section_robot(tmp_path):
    """The example two-section twin (4 motors, tip and joint sensors) through every stage:
    the files carry its widths and names, the report labels its figures with them."""
    twin = TwinConfig.load(TWO_SECTIONS)
    result = run_pipeline(
        tmp_path, replace(TINY, seeds=1, identification_samples=600), twin, log=lambda line: None
    )
    assert result["stages_run"] == [stage.name for stage in STAGES]
    # 4 × 6 command→output paths identify on 4 × the endoscope profile's samples, recorded
    resolved = json.loads((tmp_path / "pipeline_config.json").read_text())["profile"]
    assert resolved["identification_samples"] == 2400
    assert len(read_recording(tmp_path / "sysid" / "identification.parquet").commands_mm) == 2400
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["missing_figures"] == []
    outputs = ["x", "y", "z", "x_joint", "y_joint", "z_joint"]
    assert list(summary["narx"]["free_run_rmse_mm"]) == outputs
    assert summary["analysis"]["plant_lag_pair"].startswith("A1_to_")
    controller = load_mpc_controller(tmp_path / "mpc" / "mpc_controller.json")
    assert controller.channels.command_names == ("A1", "B1", "A2", "B2")
    sweep = json.loads((tmp_path / "plant" / "sweep.json").read_text())
    assert sweep["grid"] == 3 and sweep["points"] == 81  # ⌈5^(2/4)⌉ per motor: about the endoscope's 25
    experts = json.loads((tmp_path / "experts" / "experts.json").read_text())
    assert experts["trajectories"] == 16 * 16 * ExpertConfig().per_pair  # 2⁴ points: ⌈3^(2/4)⌉ per motor
    report = (tmp_path / "report.html").read_text()
    assert "(A1→x)" in report and "x_joint" in report


@pytest.mark.slow
def test_pipeline_end_to_end_on_a_tiny_profile_then_skips_everything(tmp_path):
    tiny = TINY
    lines: list[str] = []
    first = run_pipeline(tmp_path, tiny, TwinConfig(), 1200, log=lines.append)
    assert set(first["stages"]) == {stage.name for stage in STAGES}
    # the length given replaces the profile's 1,500, recorded (the ensemble's run is as long)
    resolved = json.loads((tmp_path / "pipeline_config.json").read_text())["profile"]
    assert resolved["identification_samples"] == 1200
    for run in ("sysid/identification.parquet", "ensemble/identification.parquet"):
        assert len(read_recording(tmp_path / run).commands_mm) == 1200
    assert first["stages_run"] == [stage.name for stage in STAGES]  # what `tdcr pipeline` prints
    assert first["report"] == str(tmp_path / "report.html")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["missing_figures"] == []
    assert set(summary["sample_complexity"]["arms"]) == {"random", "student", "sim_expert"}
    beyond_arms = {"rlpd", "residual", "jump_start", "crossq", "robust_sim_expert", "mpc_residual"}
    beyond_arms |= {"mpc_alone"}
    assert beyond_arms <= set(summary["beyond"]["arms"])
    assert set(summary["global"]["arms"]) == {
        "random",
        "shaped",
        "student_residual",
        "student_regularised_strong",
    }
    for expert in ("sim_expert", "robust_sim_expert"):
        assert summary["sim_experts_zero_shot_on_plant"][expert]["rms_error_mm"] > 0
    assert (tmp_path / "report.html").stat().st_size > 100_000  # images are embedded
    assert "Thesis: —" not in (tmp_path / "report.html").read_text()
    # the sim expert the later stages start from is the best one by validation return
    expert = json.loads((tmp_path / "sim_expert" / "sim_expert.json").read_text())
    best = max(expert["evaluations"], key=lambda e: e["return"])
    assert expert["policy"] == str(tmp_path / "sim_expert" / "best_policy.pt")
    assert summary["sim_expert"]["best_evaluation"]["step"] == best["step"]
    # its lag bound is for the plant's measured lag, and its zero-shot score is the mpc stage's
    correlation = json.loads((tmp_path / "sysid" / "correlation.json").read_text())
    assert (
        expert["lag_bound"]["lag_steps"]
        == correlation["plant_lag_samples"]
        == correlation["peak_lag_samples"]["A_to_x"]
    )
    study_arms = json.loads((tmp_path / "study" / "study_config.json").read_text())["arms"]
    assert study_arms["sim_expert"]["init"] == [expert["policy"]]
    # the calibrated twin is a config any command takes, compared on the validation run with
    # the identified NARX model on the same samples (after the model's seed samples)
    calibration = json.loads((tmp_path / "calibration" / "twin.calibration.json").read_text())
    assert TwinConfig.load(tmp_path / "calibration" / "twin.json").n_segments == TwinConfig().n_segments
    validation = calibration["validation"]
    assert validation["first_sample"] == NarxModel.load(tmp_path / "sysid" / "model.npz").structure.max_delay
    assert set(validation["narx_rmse_mm"]) == set(validation["calibrated_twin_rmse_mm"]) == {"x", "y", "z"}
    assert calibration["samples"] == tiny.calibration_samples
    # the twin calibrated on the twin replays the validation run at the tracker's noise (0.1 mm),
    # below what the NARX model identified from the same run free-runs to
    calibrated, narx = validation["calibrated_twin_rmse_mm"], validation["narx_rmse_mm"]
    assert max(calibrated.values()) < 0.15 and all(calibrated[a] < narx[a] for a in narx)
    # the self-check: from parameters 10-25 % off, back to the twin the run used
    assert set(calibration["self_check"]["recovery"]) == set(SELF_CHECK_START)
    assert calibration["self_check"]["met"], calibration["self_check"]
    assert "self-check met" in (tmp_path / "report.html").read_text()
    global_trial = json.loads((tmp_path / "global/trials/random-seed0/trial.json").read_text())
    assert global_trial["description"]["evaluation_reference"] == "skew"
    # MPC beside the learned controllers, both references on the model and on the twin, and the
    # report's numbers are the stage's
    mpc = json.loads((tmp_path / "mpc" / "mpc.json").read_text())
    assert mpc["mpc_config"]["horizon"] == 10 and mpc["mpc_config"]["iterations"] == 1
    assert set(summary["controllers"]) == {"mpc", "student", "sim_expert", "robust_sim_expert"}
    for name, runs in mpc["controllers"].items():
        for backend in ("model", "plant"):
            for reference in ("step", "skew"):
                run = runs[backend][reference]
                assert summary["controllers"][name][backend][reference]["rms_error_mm"] == run["rms_error_mm"]
    for backend in ("model", "plant"):  # MPC's own limits held (the learned ones rely on the safety layer)
        for run in mpc["controllers"]["mpc"][backend].values():
            assert run["max_rate_mm"] <= 2.0 + 1e-6 and run["max_command_mm"] <= 8.0 + 1e-6
    assert mpc["controllers"]["mpc"]["plant"]["step"]["solves"] == 12 * 200
    for key, reference in (("plant", "step"), ("plant_skew", "skew")):  # one policy, one score
        on_plant = mpc["controllers"]["sim_expert"]["plant"][reference]
        assert on_plant["rms_error_mm"] == expert["rollouts"][key]["rms_error_mm"]
    controller_file = tmp_path / "mpc" / "mpc_controller.json"  # MPC for the twin
    controller = load_mpc_controller(controller_file)
    assert controller.config.horizon == 10 and controller.config.action_delay_steps == 1
    # the beyond stage's residual on it starts as MPC: its first evaluation is MPC's own
    residual = json.loads((tmp_path / "beyond/trials/mpc_residual-seed0/trial.json").read_text())
    local = assemble(RunSpec(backend="plant", task="local"))
    assert residual["evaluations"][0]["score_mm"] == local.evaluator(controller)["score_mm"]
    lines.clear()
    again = run_pipeline(tmp_path, tiny, TwinConfig(), 1200, log=lines.append)
    assert all("up to date, skipped" in line for line in lines)
    assert again["stages_run"] == [] and set(again["stages"]) == set(first["stages"])
    assert json.loads((tmp_path / "mpc" / "mpc.json").read_text()) == mpc  # not recomputed


def test_a_stage_reruns_when_its_budget_changes_and_resumes_otherwise(tmp_path):
    """The runner with the real stage declarations (reads, upstream, outputs) and recording
    stand-ins for their work: an unchanged run skips everything, a new MPC horizon reruns MPC,
    the study arm that runs on MPC's controller file (beyond) and the report only, a deleted
    MPC output reruns MPC; a new identification length reruns every stage but the two that
    use no identified model (the plant's sweep, the local policy from scratch)."""
    ran: list[str] = []

    def stand_in(stage):
        def run(ctx):
            ran.append(stage.name)
            for output in stage.outputs:
                ctx.path(output).parent.mkdir(parents=True, exist_ok=True)
                ctx.path(output).write_text(stage.name)
            return {}

        return replace(stage, run=run)

    stages = [stand_in(stage) for stage in STAGES]
    quick, twin = PROFILES["quick"], TwinConfig()
    run_stages(stages, tmp_path, quick, twin, log=lambda _: None)
    assert ran == [stage.name for stage in STAGES]
    ran.clear()
    run_stages(stages, tmp_path, quick, twin, log=lambda _: None)
    assert ran == []
    run_stages(stages, tmp_path, replace(quick, mpc_horizon=30), twin, log=lambda _: None)
    assert ran == ["mpc", "beyond", "identification_length", "report"]
    ran.clear()
    (tmp_path / "mpc" / "mpc.json").unlink()
    run_stages(stages, tmp_path, replace(quick, mpc_horizon=30), twin, log=lambda _: None)
    assert ran == ["mpc", "beyond", "identification_length", "report"]
    ran.clear()
    longer = replace(quick, mpc_horizon=30, identification_samples=9_000)
    run_stages(stages, tmp_path, longer, twin, log=lambda _: None)
    assert ran == [stage.name for stage in STAGES if stage.name not in ("plant", "local")]
