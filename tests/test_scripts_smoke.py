"""Every script under ``benchmarks/`` and ``scripts/`` run at a tiny size (CleanRL's habit: each
script gets a smoke run), so a change that breaks one fails the suite instead of the next person
who runs it.

Each test runs the script as its users do, ``python benchmarks/<script>.py ...`` in a subprocess
from the repository root, on inputs made here (a synthetic linear NARX model whose behaviour is
known exactly, constant policies, a hand-made pipeline folder), and checks what it prints against
what can be derived: counts, hand-counted FLOPs, figures a script compares with themselves,
exact recoveries of the linear model. The timeout only catches a hang. ``benchmarks/narx_fit.py``
has its own test file (:data:`OWN_TESTS`).

The subprocesses run PyTorch and BLAS on one thread (``OMP_NUM_THREADS=1``): the suite runs two
workers on two cores, where a second thread per process only waits (``sac_speed.py`` measured
1,150 ms per step with two threads against 19 ms with one on the loaded machine).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import numpy as np
import pytest
import torch

from tdcr.experts.trajectories import ExpertConfig, generate_experts
from tdcr.plant import TwinConfig, endoscope_channels
from tdcr.plant.events import TwinEvent
from tdcr.plant.reach import settled_distance_mm
from tdcr.plant.twin import settled_positions_mm
from tdcr.policies.policy_file import PolicyFile, save_policy
from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.replay import policy_transitions
from tdcr.sysid.narx import NarxModel
from tdcr.sysid.recording import Recording, base_metadata
from tdcr.sysid.synthetic import linear_narx

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 600.0
"""Timeout that only catches a hang (the slowest run here takes about a minute)."""
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
LINEAR_GAIN_MM_PER_MM = 70.0 / 8.0
"""The linear model's settled tip displacement per mm of tendon (:func:`linear_narx`)."""
OWN_TESTS = {"benchmarks/narx_fit.py": "tests/test_benchmark_narx_fit.py"}
"""Scripts whose smoke runs live in another test file."""


def completed_script(
    script: str, *args: object, python: str = sys.executable, env: dict | None = None
) -> subprocess.CompletedProcess:
    """``script`` (relative to the repository root) run with ``args``, whatever its exit status."""
    return subprocess.run(
        [python, str(ROOT / script), *map(str, args)],
        cwd=ROOT,
        env=env or ENV,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )


def run_script(script: str, *args: object, python: str = sys.executable, env: dict | None = None) -> str:
    """Run ``script`` (relative to the repository root) with ``args``; fail showing its output
    unless it exits 0; its stdout."""
    completed = completed_script(script, *args, python=python, env=env)
    assert completed.returncode == 0, (
        f"{script} exited {completed.returncode}\nstdout:\n{completed.stdout[-3000:]}\n"
        f"stderr:\n{completed.stderr[-6000:]}"
    )
    return completed.stdout


def last_json(stdout: str) -> dict:
    """The JSON object a script printed last (one line, or indented over several)."""
    start = stdout.rfind("\n{") + 1 if "\n{" in stdout else stdout.find("{")
    return json.loads(stdout[start:])


def finite_positive(values: dict) -> bool:
    return all(isinstance(v, float) and math.isfinite(v) and v > 0 for v in values.values())


def constant_policy(path: Path, observation_size: int, action: list[float]) -> Path:
    """A policy file whose deterministic action is ``action`` whatever it observes (its output
    layer's weights are zero, its bias ``atanh(action)``)."""
    actor = torch.nn.Module()
    actor.latent_pi = torch.nn.Sequential(torch.nn.Linear(observation_size, 8), torch.nn.ReLU())
    actor.mu = torch.nn.Linear(8, len(action))
    with torch.no_grad():
        actor.mu.weight.zero_()
        actor.mu.bias.copy_(torch.atanh(torch.tensor(action)))
    return save_policy(path, actor, observation_size, len(action), [8])


@pytest.fixture(scope="module")
def linear_model_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("linear") / "model.npz"
    linear_narx().save(path)
    return path


# --- the inventory -----------------------------------------------------------------------------
SMOKES = {
    "benchmarks/action_chatter.py": "test_action_chatter",
    "benchmarks/adaptation.py": "test_adaptation",
    "benchmarks/bench_ros.py": "test_bench_ros",
    "benchmarks/beyond_study.py": "test_beyond_study",
    "benchmarks/calibration.py": "test_calibration_benchmark",
    "benchmarks/continuous_rod.py": "test_continuous_rod",
    "benchmarks/dead_time_variant.py": "test_dead_time_variant",
    "benchmarks/env_speed.py": "test_env_speed",
    "benchmarks/experts_speed.py": "test_experts_speed",
    "benchmarks/learner_speed.py": "test_learner_speed",
    "benchmarks/mpc.py": "test_mpc_on_the_protocol",
    "benchmarks/narx_baseline.py": "test_narx_baseline_scores_our_model",
    "benchmarks/narx_speed.py": "test_narx_speed",
    "benchmarks/plant_speed.py": "test_plant_speed",
    "benchmarks/rate_limit_need.py": "test_rate_limit_need",
    "benchmarks/reference_reach.py": "test_reference_reach",
    "benchmarks/sac_speed.py": "test_sac_speed",
    "benchmarks/sim_expert_learners.py": "test_sim_expert_learners_apg",
    "benchmarks/soak.py": "test_soak",
    "benchmarks/study_executors.py": "test_study_executors",
    "scripts/ros-setup.sh": "test_ros_setup_in_a_fresh_venv",
    "scripts/ros2-setup.sh": "test_ros2_setup_checks_this_venv",
}
"""Script → the test here that runs it."""


def test_every_script_has_a_smoke_run():
    scripts = {
        str(path.relative_to(ROOT))
        for folder in ("benchmarks", "scripts")
        for path in (ROOT / folder).iterdir()
        if path.is_file() and path.suffix in (".py", ".sh")
    }
    assert scripts == set(SMOKES) | set(OWN_TESTS)
    assert all(callable(globals().get(name)) for name in SMOKES.values())
    assert all((ROOT / test).is_file() for test in OWN_TESTS.values())


# --- benchmarks ----------------------------------------------------------------------------------
def test_action_chatter(tmp_path):
    """Constant policies hold their action: no change from step to step, no spread."""
    policies = [
        constant_policy(tmp_path / f"constant{k}.pt", 90, action)
        for k, action in enumerate(([0.0, 0.0], [0.5, -0.25]))
    ]
    lines = run_script("benchmarks/action_chatter.py", *policies).strip().splitlines()
    results = [json.loads(line) for line in lines]
    assert [r["policy"] for r in results] == [str(p) for p in policies]
    for result in results:
        assert result["mean_action_change"] == [0.0, 0.0]
        assert result["action_std"] == [0.0, 0.0]
        assert math.isfinite(result["mean_error_mm"]) and result["mean_error_mm"] > 0
    # a different held command settles the tip elsewhere
    assert results[0]["mean_error_mm"] != results[1]["mean_error_mm"]


def test_bench_ros():
    """The twin in-process, over a real roscore and over ROS 2 (the script starts its own graphs):
    each paces readings at 40 Hz; in-process, nothing but a return stands between reading and caller."""
    result = last_json(run_script("benchmarks/bench_ros.py", "--samples", 40))
    assert result["samples"] == 40 and set(result["transports"]) == {"twin", "ros1", "ros2"}
    for run in result["transports"].values():
        assert 30.0 < run["reading_rate_hz"] < 50.0
        assert run["deadline_misses"] >= 0 and run["skipped_readings"] >= 0
        for timing in (run["step_wait_ms"], run["added_latency_ms"]):
            assert 0 < timing["median"] <= timing["p99"] <= timing["max"]
        # square-wave commands inside ±8 mm with no rate limit: nothing for the layer to do
        assert run["safety_interventions"] == {}
    assert result["transports"]["twin"]["added_latency_ms"]["median"] < 1.0


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Path:
    """What ``beyond_study.py`` reads from a finished quick pipeline, made small: the linear
    model, two more as the ensemble, experts of one iteration per pair, and as the pipeline's sim
    expert a constant policy with one episode of rollouts."""
    root = tmp_path_factory.mktemp("pipeline")
    for folder in ("sysid", "ensemble", "experts", "sim_expert"):
        (root / folder).mkdir()
    model = linear_narx()
    model.save(root / "sysid/model.npz")
    linear_narx(0.6).save(root / "ensemble/model-seed1.npz")
    linear_narx(0.5).save(root / "ensemble/model-multisine.npz")
    generate_experts(model, ExpertConfig(per_pair=1, max_iterations=2)).save(root / "experts/experts.npz")
    assembled = assemble(RunSpec(backend="model", model_path=str(root / "sysid/model.npz"), task="global"))
    size = assembled.env.observation_space.shape[0]
    policy = constant_policy(root / "sim_expert/best_policy.pt", size, [0.2, -0.1])
    transitions = policy_transitions(PolicyFile(policy), assembled.env, 1, 0)
    transitions.to_parquet(root / "sim_expert/rollouts.parquet", {})
    return root


def test_beyond_study(pipeline, tmp_path):
    """Students, the robust sim expert, a local and a global study: each input goes where the
    script says (the robust expert trained on the ensemble, its policy in its arm). The plain sim
    expert is already there (a finished part, skipped: the script reports its plant figures as
    they are, less the plot)."""
    out = tmp_path / "beyond"
    inputs = out / "inputs"
    plain = {"rms_error_mm": 12.5, "steady_state_error_mm": 3.25}
    (inputs / "sim_expert").mkdir(parents=True)
    finished = {"policy": "plain.pt", "rollouts": {"plant": {**plain, "plot": "rollout_plant.png"}}}
    (inputs / "sim_expert/sim_expert.json").write_text(json.dumps(finished))
    result = last_json(
        run_script(
            "benchmarks/beyond_study.py",
            *("--pipeline", pipeline, "--out", out, "--seeds", 1, "--episodes", 1),
            *("--global-episodes", 1, "--expert-steps", 200, "--workers", 1, "--clone-epochs", 1),
            *("--arms", "robust_sim_expert", "--global-arms", "random"),
        )
    )
    zero_shot = result["sim_experts_zero_shot_on_plant"]
    assert zero_shot["sim_expert"] == plain
    assert not (inputs / "sim_expert/run.json").exists()
    robust = zero_shot["robust_sim_expert"]
    assert math.isfinite(robust["rms_error_mm"]) and robust["rms_error_mm"] > 0 and "plot" not in robust
    assert set(result["local"]) == {"robust_sim_expert"}
    assert set(result["global"]) == {"random"}
    assert all(arm["seeds"] == 1 for study in ("local", "global") for arm in result[study].values())
    assert (inputs / "clone/student-seed0.pt").is_file()
    run = json.loads((inputs / "robust_sim_expert/run.json").read_text())
    assert run["total_steps"] == 200
    ensemble = [str(pipeline / "ensemble" / name) for name in ("model-seed1.npz", "model-multisine.npz")]
    assert run["spec"]["ensemble_paths"] == ensemble and run["spec"]["randomise_delay_steps"] == 2
    local = json.loads((out / "local/study_config.json").read_text())
    robust_policy = json.loads((inputs / "robust_sim_expert/sim_expert.json").read_text())["policy"]
    assert local["arms"]["robust_sim_expert"]["init"] == [robust_policy]
    global_ = json.loads((out / "global/study_config.json").read_text())
    assert global_["spec"]["task"] == "global" and global_["spec"]["reward_axes"] == "xz"


def test_beyond_study_refuses_an_unknown_arm_before_any_work(tmp_path):
    completed = completed_script(
        "benchmarks/beyond_study.py", "--out", tmp_path / "out", "--arms", "random,nonsense"
    )
    assert completed.returncode == 1
    assert "--arms: unknown arm(s) nonsense; known: random, student" in completed.stderr
    assert not (tmp_path / "out").exists()


def test_adaptation(linear_model_path):
    """One change (a 12 g tip payload, sized on the command line) after 2 slots, 2 slots after
    it, frozen and adaptive MPC on a linear model: one record per arm with a score per goal slot
    (2 of the 4 slots), the steady command a fraction of the tendon limit, and the change
    scheduled at the first slot after ``--before`` on the twin's clock."""
    result = last_json(
        run_script(
            "benchmarks/adaptation.py",
            *("--model", linear_model_path, "--events", "tip_payload=0.012", "--prior", "100"),
            *("--before", 2, "--after", 2, "--horizon", 5, "--iterations", 1),
            *("--reach-grid", 3, "--reach-evaluations", 3, "--reach-settle-s", 4),
        )
    )
    runs = result["events"]["tip_payload=0.012"]
    assert set(runs) == {"mpc", "adaptive-100"}
    for (run,) in runs.values():
        assert len(run["goal_slot_errors_mm"]) == 2
        assert run["after_max_mm"] == pytest.approx(run["goal_slot_errors_mm"][1], abs=5e-4)
        assert math.isfinite(run["solve_p99_ms"]) and 0.0 < run["after_command_max"] <= 1.0
    assert runs["adaptive-100"][0]["refits"]["refits"] == 0  # 800 steps: the 1,600-sample window never fills
    # the twin's clock at the first closed-loop step (after assembly and a reset) + 2 slots of 5 s
    assert result["change_at_s"] == pytest.approx(10.0 + 2 * 5.0)
    assert result["changes"]["tip_payload=0.012"] | {"at_s": None} == {
        "at_s": None,
        "kind": "tip_payload",
        "value": 0.012,
        "tendon": "",
        "command_mm": [],
    }
    # the reach floor: the goal's distance from the settled tip of the command it reports, on
    # the twin with the payload, no farther than from any of the 3 × 3 grid's points it started
    # from; 9 grid holds and at most 3 per Nelder–Mead start (3 of them)
    reach, goal = result["reach"]["tip_payload=0.012"], np.array(result["goal_mm"])
    loaded = TwinConfig(events=(TwinEvent(0.0, "tip_payload", 0.012),))

    def distance(fraction) -> float:
        return settled_distance_mm(loaded, goal, fraction, 4.0, 2.0)

    assert reach["floor_mm"] == pytest.approx(distance(reach["command"]), abs=1e-9)
    assert reach["floor_mm"] <= min(distance((u, v)) for u in (-1, 0, 1) for v in (-1, 0, 1)) + 1e-9
    assert 9 + 1 < reach["holds"] <= 9 + 3 * 3 + 1  # and one to read the settled tip


def test_reference_reach(tmp_path):
    """The skew sine of the built-in twin, a floor every 600 samples (5 of its 2,400), no lag:
    the lag bound is then 0 and the reach-and-lag bound the reach's RMS; each floor is its
    goal's distance from the tip its command settles at (1 s holds), the largest is the
    reported maximum, and the figure is drawn."""
    plot = tmp_path / "reach.png"
    result = last_json(
        run_script(
            "benchmarks/reference_reach.py",
            *("--grid", 3, "--every", 600, "--evaluations", 3, "--hold-s", 1, "--lag-steps", 0),
            *("--workers", 1, "--plot", plot),
        )
    )
    floors = result["floors"]
    assert [f["sample"] for f in floors] == [0, 600, 1200, 1800, 2399]
    assert result["lag_bound_rms_mm"] == 0.0
    assert result["reach_lag_bound_rms_mm"] == pytest.approx(result["reach_rms_mm"], rel=1e-12)
    twin = TwinConfig()
    for floor in floors[:2]:
        command = tuple(twin.tendon_limit_mm * v for v in floor["command"])
        settled = settled_positions_mm(twin, command, 1.0)
        np.testing.assert_allclose(floor["settled_mm"], settled, atol=1e-9)
        assert floor["floor_mm"] == pytest.approx(np.linalg.norm(settled - floor["goal_mm"]), abs=1e-9)
    assert result["reach_max_mm"] == max(f["floor_mm"] for f in floors)
    assert result["out_of_reach_share"] == np.mean([f["floor_mm"] > 0.5 for f in floors])
    assert plot.stat().st_size > 10_000


def test_calibration_benchmark():
    """One drawn twin, 4 s recorded, two free parameters: one line per twin, then the summary."""
    free = ("transport_delay_s", "youngs_modulus_pa")
    lines = run_script(
        "benchmarks/calibration.py",
        *("--twins", 1, "--samples", 160, "--validation-samples", 60, "--workers", 1, "--free", *free),
    ).splitlines()
    twin, summary = (json.loads(line) for line in lines)
    assert set(twin["errors"]) == set(free) and twin["twin_runs"] > len(free)
    assert summary["twins"] == 1 and summary["all_tolerances_met"] == int(twin["met"])
    assert summary["max_abs_error"] == {name: abs(twin["errors"][name]) for name in free}
    assert summary["wall_s_max"] == summary["wall_s_median"] == twin["wall_s"] and summary["cpu"]


def test_continuous_rod():
    """Issue 24's target: the twin's 8 mm tendon step within 2 % of the x span (max over 0–3 s)
    of the converged continuous rod (80 elements; 160 differ from them by 0.02 mm). Statically
    the chain at segment midpoints is the rod's trapezoidal rule, chord·θ²/12 ≈ 0.03 mm off,
    0.02 % of span, beside the kinked chords' moment arm (0.04 % measured): within 0.2 %; its
    first mode within 1 % (the 2.5 ms timestep's share: 0.3 % measured on the rod)."""
    result = last_json(run_script("benchmarks/continuous_rod.py", "--json", "--elements", 80, "--steps", 8))
    row = result["steps"]["8 mm"]
    assert row["max_diff_percent_span"] < 2.0
    assert abs(row["settled_diff_percent_span"]) < 0.2
    assert row["first_mode_twin_hz"] == pytest.approx(row["first_mode_rod_hz"], rel=0.01)


def test_dead_time_variant():
    """Both twins measured by the fidelity report's analyses: the variant's fields are those of
    examples/thesis_dead_time.json, and each twin reports its own delay and motor lag."""
    result = last_json(
        run_script(
            "benchmarks/dead_time_variant.py",
            "--json",
            "--analyses",
            "cross_correlation,step_response",
            "--samples",
            120,
        )
    )
    variant = json.loads((ROOT / "examples" / "thesis_dead_time.json").read_text())
    assert result["variant_fields"] == variant
    default, thesis = result["twins"]["default"], result["twins"]["thesis_dead_time"]
    assert default["transport_delay_s"] == TwinConfig().transport_delay_s
    assert thesis["transport_delay_s"] == variant["transport_delay_s"]
    assert thesis["motor_timeconst_s"] == variant["motor_timeconst_s"]
    for twin in (default, thesis):
        # the lag-wise normalisation of a 120-sample run can put |correlation| a little above 1
        assert 0 <= twin["plant_lag_samples"] <= 40 and 0 < twin["peak_correlation"] < 1.1
        assert math.isfinite(twin["overshoot_percent"])


def test_env_speed():
    result = last_json(run_script("benchmarks/env_speed.py", "--json", "--steps", 64))
    batched = {
        f"batched{n}{kind}_env_steps_per_{clock}"
        for n in (1, 64, 1024)
        for kind in ("", "_randomised")
        for clock in ("s", "cpu_s")
    }
    single = {"model_single_steps_per_s", "model_vector16_env_steps_per_s", "plant_twin_steps_per_s"}
    assert set(result) == single | batched
    assert finite_positive(result)


def test_experts_speed(linear_model_path):
    """One trajectory per ordered pair of the 3 × 3 grid; the 9 pairs that start at their goal
    hold it exactly (zero tracking cost)."""
    result = last_json(
        run_script(
            "benchmarks/experts_speed.py",
            *("--json", "--model", linear_model_path),
            *("--sample", 1, "--per-pair", 1, "--max-iterations", 3),
        )
    )
    assert result["trajectories"] == 81
    percentiles = result["tracking_cost_percentiles_0_25_50_75_100"]
    assert percentiles == sorted(percentiles) and percentiles[0] == pytest.approx(0.0, abs=1e-9)
    assert result["batch_seconds"] > 0
    assert result["one_by_one_extrapolated_seconds_81_pairs"] == pytest.approx(
        81 * result["one_by_one_seconds_per_pair"]
    )
    assert math.isfinite(result["one_by_one_minus_batch_cost_mean"])


def test_learner_speed():
    """SB3's and the fused update on [8, 8] networks, UTD 2. One update's matmul FLOPs by hand, for
    a 90-dimensional observation and 2 actions: actor 2·(90·8 + 8·8 + 8·4), critic 2·(92·8 + 8·8 +
    8·1); the fused step costs 4 actors + 12 critics per sample, × 256 samples."""
    result = last_json(
        run_script(
            "benchmarks/learner_speed.py",
            *("--json", "--nets", "8x8", "--utds", 2, "--learners", "sb3,fused"),
            *("--updates", 4, "--repeats", 1, "--threads", 1),
        )
    )
    actor, critic = 2 * (90 * 8 + 8 * 8 + 8 * 4), 2 * (92 * 8 + 8 * 8 + 8 * 1)
    assert result["8x8_update_mflop"] == pytest.approx(256 * (4 * actor + 12 * critic) / 1e6)
    assert result["8x8_utd2_sb3_over_fused"] == pytest.approx(
        result["8x8_utd2_sb3_ms"] / result["8x8_utd2_fused_ms"]
    )
    floor = 1000 * 2 * result["8x8_update_mflop"] * 1e6 / (result["8x8_matmul_gflops"] * 1e9)
    assert result["8x8_utd2_floor_ms"] == pytest.approx(floor)
    timings = {k: v for k, v in result.items() if k.endswith(("_ms", "_s"))}
    assert len(timings) == 5 and finite_positive(timings)
    assert result["before"]["torch_threads"] == 1


def test_mpc_on_the_protocol(linear_model_path, tmp_path):
    """A one-step horizon and one iteration per solve on the model and the twin: every step of
    the 12-goal references (× 200 steps) is a solve, within the iteration cap and the controller's
    own rate limit, so the safety layer (set to that limit) never steps in."""
    result = last_json(
        run_script(
            "benchmarks/mpc.py",
            *("--model", linear_model_path, "--horizon", 1, "--iterations", 1),
            *("--out", tmp_path, "--no-realtime"),
        )
    )
    assert result["config"]["horizon"] == 1 and result["config"]["iterations"] == 1
    for backend in ("model", "plant"):
        for reference in ("step", "skew"):
            entry = result[backend][reference]
            assert entry["solves"] == 12 * 200
            assert entry["mean_iterations"] <= 1
            assert entry["max_rate_mm"] <= result["config"]["max_step_mm"] + 1e-6
            assert 0 < entry["solve_median_ms"] <= entry["solve_p99_ms"]
    assert result["plant"]["step"]["safety_interventions"] == {}
    assert "plant_realtime" not in result
    for target in result["targets"].values():
        assert target["met"] == (target["measured"] <= target["target"])
    assert (tmp_path / "plant/mpc.json").is_file()


def test_mpc_floor(linear_model_path, tmp_path):
    """On the linear model every goal lies within half a cell of the 201 × 201 command grid
    (0.08 mm of tendon) of a settled position: at most 0.04·√2 mm × 8.75 mm/mm away. The twin's
    floor is read off a hand-made sweep CSV (a plane at z = -180 mm)."""
    levels = np.linspace(-8.0, 8.0, 5)
    rows = [
        (a, b, LINEAR_GAIN_MM_PER_MM * a, LINEAR_GAIN_MM_PER_MM * b, -180.0) for a in levels for b in levels
    ]
    sweep = tmp_path / "sweep.csv"
    np.savetxt(sweep, rows, delimiter=",", header="a_mm,b_mm,x_mm,y_mm,z_mm", comments="")
    result = last_json(run_script("benchmarks/mpc.py", "--model", linear_model_path, "--floor", sweep))
    bound = 0.04 * math.sqrt(2) * LINEAR_GAIN_MM_PER_MM
    assert len(result["model"]["per_goal_mm"]) == 12
    assert max(result["model"]["per_goal_mm"]) <= bound + 1e-9
    twin = result["twin"]["per_goal_mm"]
    assert len(twin) == 12 and all(math.isfinite(d) and d >= 0 for d in twin)
    assert result["twin"]["mean_mm"] == pytest.approx(np.mean(twin))


def linear_recording(model: NarxModel, kind: str, seed: int, count: int = 400) -> Recording:
    """A run of the linear model itself: held random commands, positions its free run."""
    rng = np.random.default_rng(seed)
    commands = np.repeat(rng.uniform(-8, 8, (count // 20, 2)), 20, axis=0)
    seeds = np.tile([10.0, -5.0, -190.0], (model.structure.max_delay, 1))
    return Recording(
        time_s=np.arange(count) * 0.025,
        commands_mm=commands,
        displacement_mm=np.column_stack([commands, -commands[:, ::-1]]),
        tension_n=np.full((count, 4), 0.15),
        positions_mm=model.free_run_mm(commands, seeds),
        valid=np.ones(count, dtype=bool),
        repaired=np.zeros(count, dtype=bool),
        clipped=np.zeros(count, dtype=bool),
        metadata=base_metadata(kind, endoscope_channels(), complete=True),
    )


@pytest.fixture(scope="module")
def narx_data(tmp_path_factory) -> Path:
    """``narx_baseline.py``'s input folder: the linear model (with a logged fit time) and two runs
    of it."""
    folder = tmp_path_factory.mktemp("narx_data")
    model = linear_narx()
    model.metadata["seconds"] = {"total": 0.0}
    model.save(folder / "model.npz")
    linear_recording(model, "identification", 0).write(folder / "identification.parquet")
    linear_recording(model, "validation", 1).write(folder / "validation.parquet")
    return folder


def test_narx_baseline_scores_our_model(narx_data):
    """``--degrees ''`` needs no SysIdentPy: our model's free run of its own run is exact."""
    result = last_json(
        run_script("benchmarks/narx_baseline.py", "--json", "--data", narx_data, "--degrees", "")
    )
    assert set(result["models"]) == {"ours"}
    assert result["identification_samples"] == result["validation_samples"] == 400
    assert result["range_mm"] == [140.0, 140.0, 40.0]
    ours = result["models"]["ours"]
    assert ours["rmse_mm"] == pytest.approx([0, 0, 0], abs=1e-9)
    assert ours["bias_mm"] == pytest.approx([0, 0, 0], abs=1e-9)
    table = run_script("benchmarks/narx_baseline.py", "--data", narx_data, "--degrees", "").splitlines()
    assert table[0].startswith("model (free run, validation)") and table[1].startswith("ours: NARX")


def test_narx_baseline_frols(narx_data):
    """The baseline needs SysIdentPy, which lives in ``.venv-baseline`` (the script's docstring).
    Where it is importable, degree-1 FROLS recovers the linear model exactly (x = 0.7·x(k-1) +
    2.625·u_A(k-1): 0.3 × 70/8); where not, the script stops saying how to set it up."""
    baseline = ROOT / ".venv-baseline/bin/python"
    python = str(baseline) if baseline.exists() else sys.executable
    probe = subprocess.run([python, "-c", "import sysidentpy"], capture_output=True, timeout=HANG_S)
    arguments = ["--json", "--data", narx_data, "--degrees", "1", "--terms", "3"]
    if probe.returncode == 0:
        env = {**ENV, "PYTHONPATH": str(ROOT)}  # the docstring's command: tdcr from the tree
        result = last_json(run_script("benchmarks/narx_baseline.py", *arguments, python=python, env=env))
        frols = result["models"]["frols_degree1"]
        assert frols["rmse_mm"] == pytest.approx([0, 0, 0], abs=1e-6)
        assert frols["terms"]["x"][:2] == ["7.0000E-01 y(k-1)", "2.6250E+00 x1(k-1)"]
    else:
        completed = completed_script("benchmarks/narx_baseline.py", *arguments, python=python)
        assert completed.returncode == 1
        assert "No module named 'sysidentpy': run this with .venv-baseline" in completed.stderr


def test_narx_speed(linear_model_path):
    for model in ([], ["--model", linear_model_path]):
        result = last_json(run_script("benchmarks/narx_speed.py", "--json", "--steps", 200, *model))
        assert set(result) == {
            "single_steps_per_s",
            "batch_1024_env_steps_per_s",
            "batch_4096_env_steps_per_s",
        }
        assert finite_positive(result)


def test_plant_speed():
    """The default twin, compared with itself, differs by nothing; the real-time factor is the
    speed × the 25 ms control period."""
    result = last_json(
        run_script("benchmarks/plant_speed.py", "--json", "--steps", 20, "--repeats", 1, "--grid", 1)
    )
    variants = result["variants"]
    assert len(variants) == 5
    default = variants["default (20 segments, 2.5 ms)"]
    assert default["speed_ratio_vs_default"] == 1.0
    assert (
        default["static_max_diff_mm"] == default["dynamic_rms_diff_mm"] == default["dynamic_max_diff_mm"] == 0
    )
    for entry in variants.values():
        assert entry["real_time_factor"] == pytest.approx(entry["steps_per_s"] * 0.025)
        assert entry["steps_per_s"] > 0 and math.isfinite(entry["static_max_diff_mm"])
    assert result["hold_1h_wall_s"] > 0
    two = result["two_sections"]
    assert two["speed_ratio_vs_default"] == pytest.approx(two["steps_per_s"] / default["steps_per_s"])


def test_rate_limit_need(linear_model_path):
    """Commands lie in ±8 mm, so no step exceeds 16 mm; a quantile is at most the maximum."""
    result = last_json(
        run_script(
            "benchmarks/rate_limit_need.py",
            *("--model", linear_model_path, "--pairs", 1, "--max-iterations", 2),
        )
    )
    assert result["expert_pairs"] == 1
    assert 0 < result["square_wave_p99_step_mm"] <= result["square_wave_max_step_mm"] <= 16.0
    assert 0 < result["multisine_max_step_mm"] <= 16.0
    assert 0 <= result["experts_p50_step_mm"] <= result["experts_p90_step_mm"]
    assert result["experts_p90_step_mm"] <= result["experts_max_step_mm"] <= 16.0


def test_sac_speed():
    """Each recipe's agent (one thread: ``OMP_NUM_THREADS=1``) past a 10-step random start."""
    result = last_json(run_script("benchmarks/sac_speed.py", "--json", "--steps", 5, "--learning-starts", 10))
    recipes = ("sac_utd1", "sac_utd10", "rlpd_utd4", "prior_regularised_utd1", "droq_utd5", "crossq_utd1")
    assert set(result) == {f"{name}_threads1_ms_per_step" for name in recipes}
    assert finite_positive(result)


def sim_expert_summary(learner: str, model: Path, out: Path, *options: object) -> dict:
    result = last_json(
        run_script(
            "benchmarks/sim_expert_learners.py",
            *("--model", model, "--learner", learner, "--out", out, "--json", *options),
        )
    )
    for where in ("step", "skew", "plant", "plant_skew"):
        metrics = [result[f"{where}.{key}"] for key in ("steady_state_error_mm", "rms_error_mm")]
        assert all(math.isfinite(m) and m > 0 for m in metrics)
    assert result["lag_bound.rms_error_mm"] > 0
    for name in ("policy.pt", "sim_expert.json", "rollouts.parquet", "training.png"):
        assert (out / name).is_file()
    return result


def test_sim_expert_learners_apg(linear_model_path, tmp_path):
    """The kept policy is the one with the lowest validation steady-state error, so its step
    rollout on the model (the validation's reference) scores that lowest value."""
    apg = json.dumps({"batch": 4, "horizon": 20, "goal_bank": 0, "evaluations": 2})
    summary = sim_expert_summary("apg", linear_model_path, tmp_path, "--iterations", 2, "--apg", apg)
    assert summary["learner"] == "apg" and summary["config"]["batch"] == 4
    evaluations = json.loads((tmp_path / "sim_expert.json").read_text())["evaluations"]
    assert len(evaluations) == 2
    best = min(e["steady_state_error_mm"] for e in evaluations)
    assert summary["step.steady_state_error_mm"] == pytest.approx(best, rel=1e-9)


def test_sim_expert_learners_sac(linear_model_path, tmp_path):
    """Batched SAC, evaluated once at the end: that evaluation and the sim expert's step rollout
    on the model are the same run of the same policy."""
    summary = sim_expert_summary("sac", linear_model_path, tmp_path, "--n-envs", 4, "--vector-steps", 12)
    assert summary["learner"] == "sac-batched"
    assert summary["n_envs"] == 4 and summary["vector_steps"] == 12
    payload = json.loads((tmp_path / "sim_expert.json").read_text())
    assert payload["policy"] == str(tmp_path / "policy.pt")
    (evaluation,) = payload["evaluations"]
    assert evaluation["step"] == 4 * 12
    assert summary["step.rms_error_mm"] == pytest.approx(evaluation["rms_error_mm"], rel=1e-9)


def test_soak():
    """400 random commands under a 1 mm rate limit: nearly every step is rate-limited; the
    measured invalid fractions are whole counts of readings, the whole run's the mean of its two
    equal intervals."""
    lines = run_script(
        "benchmarks/soak.py", "--steps", 400, "--intervals", 2, "--max-step-mm", 1
    ).splitlines()
    assert lines[0].startswith("400 steps = 0.00 h simulated")
    header = lines.index(next(line for line in lines if line.split()[:2] == ["step", "RSS"]))
    rows = [line.split() for line in lines[header + 1 : header + 3]]
    assert [int(row[0]) for row in rows] == [200, 400]
    interval_percent = [float(row[2]) for row in rows]
    for percent in interval_percent:
        assert 0 <= percent <= 100 and (percent * 200 / 100) == pytest.approx(round(percent * 2), abs=1e-6)
    assert "divergences: 0" in lines
    interventions = next(line for line in lines if line.startswith("safety interventions:"))
    limited = int(re.search(r"'rate_limited': (\d+)", interventions).group(1))
    assert 200 < limited <= 400
    measured = float(re.search(r"measured ([\d.]+) %", lines[-1]).group(1))
    assert measured == pytest.approx(np.mean(interval_percent), abs=1e-3)


def test_study_executors():
    """One seed per arm: 2 trials, in the local pool and on a local Ray instance."""
    result = last_json(run_script("benchmarks/study_executors.py", "--json", "--seeds", 1, "--episodes", 1))
    assert set(result) == {"local_seconds_2_trials", "ray_seconds_2_trials"}
    assert finite_positive(result)


# --- scripts -------------------------------------------------------------------------------------
USE_ROS_1 = "from tdcr.plant.bench_wire import use_ros; use_ros(1)"
"""ROS 1's rospy and messages first (ROS 2's share their names, scripts/ros2-setup.sh)."""


def test_ros_setup_in_a_fresh_venv(tmp_path):
    """``scripts/ros-setup.sh`` on a throwaway venv that sees this venv's packages: it links
    exactly the ROS modules it lists, and numpy still comes from the venv, not Debian."""
    target = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(target)
    python = target / "bin/python"
    site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
        timeout=HANG_S,
    ).stdout.strip()
    (Path(site) / "shared.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    completed = subprocess.run(
        ["bash", "scripts/ros-setup.sh", target], cwd=ROOT, capture_output=True, text=True, timeout=HANG_S
    )
    assert completed.returncode == 0, completed.stderr
    assert f"numpy {np.__version__} from the venv" in completed.stdout
    listed = re.search(r'^MODULES="([^"]+)"', (ROOT / "scripts/ros-setup.sh").read_text(), re.MULTILINE)
    links = target.resolve() / "ros-python"
    assert {path.name for path in links.iterdir()} == set(listed.group(1).split())
    assert all(path.readlink().parent == Path("/usr/lib/python3/dist-packages") for path in links.iterdir())
    assert (Path(site) / "tdcr-ros.pth").read_text().strip() == str(links)
    where = subprocess.run(
        [python, "-c", f"{USE_ROS_1}; import numpy, rospy; print(numpy.__file__); print(rospy.__file__)"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=HANG_S,
    ).stdout.split()
    assert where[0].startswith(sysconfig.get_paths()["purelib"]) and where[1].startswith(str(links))


def test_ros2_setup_checks_this_venv():
    """``scripts/ros2-setup.sh``'s check on this venv (``make test`` installed the extra; the
    check installs nothing): a ROS 2 node starts, its messages are ROS 2's, numpy is the venv's."""
    completed = subprocess.run(
        ["bash", "scripts/ros2-setup.sh", Path(sys.prefix), "--check-only"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert completed.returncode == 0, completed.stderr
    assert f"starts a node; numpy {np.__version__} from the venv" in completed.stdout
