"""The command line keeps its promises: options override config files only when given, user
errors are one line (exit 2) while bugs show their traceback, bad files are refused before
anything is written, results are not overwritten without --force, resumes must match."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import write_recording

from tdcr.cli import main
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.io import file_digest
from tdcr.policies.policy_file import save_actor_of
from tdcr.sac.config import SacConfig
from tdcr.sac.learner import TdcrSAC
from tdcr.sysid.synthetic import linear_narx

GOAL = ("--goal", "35", "-17.5", "-180")


def run_json(capsys, *args: str) -> dict:
    code = main([*args, "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def refused(capsys, *args: str) -> str:
    """Run a command that must fail as a user error: exit 2, one line, no traceback."""
    assert main(list(args)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    return err


@pytest.fixture
def model_file(tmp_path) -> Path:
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    return path


def train_args(model_file: Path, out: Path, *extra: str) -> list[str]:
    return [
        "train",
        "--model",
        str(model_file),
        *GOAL,
        "--steps",
        "120",
        "--evaluations",
        "2",
        "--checkpoint-every",
        "100",
        "--out",
        str(out),
        *extra,
    ]


def saved_sac(out: Path) -> dict:
    return json.loads((out / "run.json").read_text())["sac"]


# --- options over config files ------------------------------------------------------------
def test_train_seed_and_utd_override_the_sac_config_only_when_given(tmp_path, capsys, model_file):
    sac = tmp_path / "sac.json"
    sac.write_text(json.dumps({"seed": 7, "gradient_steps": 3}))
    run_json(capsys, *train_args(model_file, tmp_path / "a", "--sac-config", str(sac)))
    assert (saved_sac(tmp_path / "a")["seed"], saved_sac(tmp_path / "a")["gradient_steps"]) == (7, 3)
    run_json(capsys, *train_args(model_file, tmp_path / "b", "--sac-config", str(sac), "--seed", "5"))
    assert (saved_sac(tmp_path / "b")["seed"], saved_sac(tmp_path / "b")["gradient_steps"]) == (5, 3)
    run_json(capsys, *train_args(model_file, tmp_path / "c", "--utd", "2"))
    assert (saved_sac(tmp_path / "c")["seed"], saved_sac(tmp_path / "c")["gradient_steps"]) == (0, 2)


def test_collect_seed_overrides_the_twin_config_only_when_given(tmp_path, capsys):
    config = tmp_path / "twin.json"
    config.write_text(json.dumps({"seed": 7}))
    sizes = ("--samples", "100", "--validation-samples", "100", "--step-samples", "80")
    for out, extra, seed in (("a", (), 7), ("b", ("--seed", "9"), 9)):
        args = ("sysid", "collect", "--config", str(config), *sizes, *extra, "--out", str(tmp_path / out))
        run_json(capsys, *args)
        assert json.loads((tmp_path / out / "config.json").read_text())["seed"] == seed


def test_pipeline_seed_and_length_override_the_profile_and_config_only_when_given(
    tmp_path, capsys, monkeypatch
):
    import tdcr.experiments.pipeline as pipeline

    seen = []

    def fake_pipeline(out, profile, twin, identification_samples, seed, **_):
        seen.append((twin.seed, seed, identification_samples))
        return {"report": str(out / "report.html"), "summary": "", "seconds": 0.0, "stages_run": []}

    monkeypatch.setattr(pipeline, "run_pipeline", fake_pipeline)
    config = tmp_path / "twin.json"
    config.write_text(json.dumps({"seed": 7}))
    out = ("--out", str(tmp_path / "p"))
    run_json(capsys, "pipeline", "--config", str(config), *out)
    run_json(capsys, "pipeline", "--config", str(config), "--seed", "9", *out)
    run_json(capsys, "pipeline", "--config", str(config), "--identification-samples", "900", *out)
    assert seen == [(7, 7, None), (9, 9, None), (7, 7, 900)]


# --- user errors vs bugs ------------------------------------------------------------------
def test_an_internal_error_shows_its_traceback_and_exit_1(capsys, monkeypatch):
    import tdcr.plant.cli as plant_cli

    def broken(config):
        raise ValueError("an internal bug")

    monkeypatch.setattr(plant_cli, "plant_info_payload", broken)
    assert main(["plant", "info"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ValueError: an internal bug" in err
    assert "bug in tdcr" in err.strip().splitlines()[-1]


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ({"youngs_modulus_pa": True}, "youngs_modulus_pa must be a number"),
        ({"n_segments": "20"}, "n_segments must be an integer"),
        ({"tracker": {"dropout_max_probability": "x"}}, "tracker.dropout_max_probability must be a number"),
        ({"tracker": {"position_noise_mm": None}}, "tracker.position_noise_mm must be a number"),
    ],
)
def test_a_twin_config_of_the_wrong_type_names_the_field(tmp_path, capsys, config, field):
    path = tmp_path / "twin.json"
    path.write_text(json.dumps(config))
    assert field in refused(capsys, "plant", "info", "--config", str(path))


def test_a_sac_config_of_the_wrong_type_names_the_field(tmp_path, capsys, model_file):
    sac = tmp_path / "sac.json"
    sac.write_text(json.dumps({"learning_rate": "fast"}))
    err = refused(capsys, *train_args(model_file, tmp_path / "run", "--sac-config", str(sac)))
    assert "learning_rate must be a number" in err and "'fast'" in err
    assert not (tmp_path / "run").exists()


# --- bad files: one line, nothing left behind ---------------------------------------------
@pytest.fixture
def policy_file(tmp_path) -> Path:
    """A valid policy file for the 90-value observation of the reaching env."""
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([35.0, -17.5, -180.0])))
    return save_actor_of(TdcrSAC("MlpPolicy", env, **SacConfig().sb3_kwargs()), tmp_path / "policy.pt")


@pytest.mark.parametrize("damage", ["empty", "truncated"])
@pytest.mark.parametrize("command", ["experts", "train", "evaluate"])
def test_a_bad_model_file_is_one_line_and_leaves_no_output(
    tmp_path, capsys, model_file, policy_file, damage, command
):
    data = model_file.read_bytes()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"" if damage == "empty" else data[: len(data) // 2])
    out = tmp_path / "out"
    args = {
        "experts": ["experts", "--model", str(bad)],
        "train": ["train", "--model", str(bad)],
        "evaluate": ["evaluate", str(policy_file), "--model", str(bad)],
    }[command]
    err = refused(capsys, *args, "--out", str(out))
    assert "bad.npz" in err and "not a readable NARX model file" in err
    assert not out.exists()


def damaged_policy(source: Path, target: Path, damage: str) -> Path:
    payload = torch.load(source, weights_only=True)
    if damage == "nan":
        payload["state_dict"]["mu.weight"][0, 0] = float("nan")
    else:  # a tensor of another shape than the layers the file names
        payload["state_dict"]["mu.weight"] = torch.zeros(2, 10)
    torch.save(payload, target)
    return target


@pytest.mark.parametrize("damage", ["nan", "shape"])
def test_a_bad_policy_file_is_named_and_leaves_no_run_behind(
    tmp_path, capsys, model_file, policy_file, damage
):
    bad = damaged_policy(policy_file, tmp_path / "bad_policy.pt", damage)
    out = tmp_path / "run"
    err = refused(capsys, *train_args(model_file, out, "--init", str(bad)))
    assert "bad_policy.pt" in err
    assert ("not a finite tensor" in err) if damage == "nan" else ("has shape [2, 10]" in err)
    assert not (out / "run.json").exists() and not (out / "logs").exists()
    evaluate_out = tmp_path / "evaluate"
    err = refused(capsys, "evaluate", str(bad), "--model", str(model_file), *GOAL, "--out", str(evaluate_out))
    assert "bad_policy.pt" in err and not evaluate_out.exists()


@pytest.mark.parametrize(
    ("column", "name"), [("time", "time_s"), ("command", "command_A_mm"), ("tension", "tension_B_n")]
)
def test_nan_in_a_recordings_signals_is_refused_by_repair_and_analyze(tmp_path, capsys, column, name):
    source = write_recording(tmp_path / "run.parquet", column, row=5)
    err = refused(capsys, "sysid", "repair", str(source))
    assert f"column {name} is not finite at row 5" in err
    assert not (tmp_path / "run.repaired.parquet").exists()
    err = refused(capsys, "sysid", "analyze", str(source), "--max-lag", "5", "--out", str(tmp_path / "a"))
    assert f"column {name} is not finite at row 5" in err
    assert not (tmp_path / "a").exists()


# --- never overwrite without --force ------------------------------------------------------
def test_results_are_not_overwritten_without_force(tmp_path, capsys, model_file, policy_file):
    recording = write_recording(tmp_path / "run.parquet")
    model, policy = str(model_file), str(policy_file)
    commands = {
        "rollout.npz": ["evaluate", policy, "--model", model, *GOAL],
        "validation.json": ["sysid", "validate", model, str(recording)],
        "correlation.json": ["sysid", "analyze", str(recording), "--max-lag", "5"],
        "demos.parquet": ["clone", "--model", model, "--experts", str(recording)],
        "robustness.json": ["robustness", "--model", model, "--experts", str(recording), "--policy", policy],
    }
    for marker, args in commands.items():
        out = tmp_path / marker.split(".")[0]
        out.mkdir()
        (out / marker).write_text("precious")
        assert "--force" in refused(capsys, *args, "--out", str(out))
        assert (out / marker).read_text() == "precious"
    out = tmp_path / "rollout"
    payload = run_json(capsys, *commands["rollout.npz"], "--out", str(out), "--force")
    assert np.load(out / "rollout.npz")["positions_mm"].shape == (200, 3)
    assert payload["plot"] == str(out / "rollout.png")


# --- resumes must repeat the run's options ------------------------------------------------
def test_train_resume_with_other_options_is_refused_naming_them(tmp_path, capsys, model_file):
    out = tmp_path / "run"
    run_json(capsys, *train_args(model_file, out))
    before = (out / "run.json").read_text()
    args = train_args(model_file, out, "--resume")
    steps = args.index("--steps") + 1
    err = refused(capsys, *args[:steps], "240", *args[steps + 1 :])
    assert "total_steps (run: 120, now: 240)" in err
    err = refused(capsys, *args, "--task", "global", "--seed", "3")
    assert "spec.task (run: 'local', now: 'global')" in err and "sac.seed (run: 0, now: 3)" in err
    assert (out / "run.json").read_text() == before
    older = json.loads(before)  # a run started before these fields existed: it had their defaults
    del older["sac"]["learner"], older["sac"]["smoothness_temporal"], older["warm_start"]["prior_pull"]
    (out / "run.json").write_text(json.dumps(older))
    err = refused(capsys, *args)  # the checkpoint vouches for the run.json it was started with
    assert "run.json: differs from what the run wrote" in err
    state_path = out / "checkpoint" / "state.json"  # as if an older tdcr had written both
    state = json.loads(state_path.read_text())
    state["files"]["run.json"] = file_digest(out / "run.json")
    state_path.write_text(json.dumps(state))
    resumed = run_json(capsys, *args)  # the same options: continues from the checkpoint at step 100
    assert resumed["steps"] == 120


def test_collect_resume_of_a_finished_run_with_other_samples_is_refused(tmp_path, capsys):
    sizes = ["--validation-samples", "100", "--step-samples", "80", "--out", str(tmp_path / "s")]
    run_json(capsys, "sysid", "collect", "--samples", "100", *sizes)
    err = refused(capsys, "sysid", "collect", "--samples", "150", *sizes, "--resume")
    assert "n_planned (run: 100, now: 150)" in err
    kept = run_json(capsys, "sysid", "collect", "--samples", "100", *sizes, "--resume")
    assert kept["identification"]["samples"] == 100


# --- small refusals -----------------------------------------------------------------------
def test_robustness_refuses_a_policy_for_another_env_before_anything_runs(tmp_path, capsys, model_file):
    from tdcr.experts.trajectories import ExpertConfig, generate_experts
    from tdcr.policies.policy_file import save_policy

    experts = tmp_path / "experts.npz"
    generate_experts(linear_narx(), ExpertConfig(grid=2, horizon=5, per_pair=1, max_iterations=2)).save(
        experts
    )
    actor = torch.nn.Module()
    actor.latent_pi = torch.nn.Sequential(torch.nn.Linear(10, 8), torch.nn.ReLU())
    actor.mu = torch.nn.Linear(8, 2)
    small = save_policy(tmp_path / "small.pt", actor, 10, 2, [8])
    out = tmp_path / "out"
    args = ("robustness", "--model", str(model_file), "--experts", str(experts), "--policy", str(small))
    err = refused(capsys, *args, "--out", str(out))
    assert "small.pt: policy expects observations of size 10, the environment gives 90" in err
    assert not out.exists()


def test_a_net_arch_given_as_a_string_is_refused_with_a_list_that_parses(tmp_path, capsys, model_file):
    sac = tmp_path / "sac.json"
    sac.write_text(json.dumps({"net_arch": "64,64"}))
    err = refused(capsys, *train_args(model_file, tmp_path / "run", "--sac-config", str(sac)))
    suggested = err.split("e.g. ")[1].split(". Got")[0]
    assert json.loads(suggested) == [64, 64]
    sac.write_text(json.dumps({"net_arch": json.loads(suggested)}))
    assert main(train_args(model_file, tmp_path / "run", "--sac-config", str(sac))) == 0


def test_more_evaluations_than_a_run_can_hold_are_refused_naming_the_most(tmp_path, capsys, model_file):
    """Evaluations sit at episode ends (200 steps): at 104·(k/2)² for k = 0, 1, 2 they round
    to 0, 0 and 200 (capped at the run's 104), only 2 distinct ones."""
    args = train_args(model_file, tmp_path / "run")
    args[args.index("--steps") + 1], args[args.index("--evaluations") + 1] = "104", "3"
    err = refused(capsys, *args)
    assert "--evaluations 3 at 104 steps gives only 2 distinct evaluations" in err and "at most 2" in err
    assert not (tmp_path / "run").exists()


def test_a_validation_run_shorter_than_the_models_delays_is_refused_naming_it(tmp_path, capsys, model_file):
    from tdcr.sysid.recording import read_recording

    short = tmp_path / "short.parquet"
    recording = read_recording(write_recording(tmp_path / "run.parquet"))
    rows = {
        name: getattr(recording, name)[:1] for name in recording.__dataclass_fields__ if name != "metadata"
    }
    type(recording)(**rows, metadata={**recording.metadata, "complete": False}).write(short)
    err = refused(capsys, "sysid", "validate", str(model_file), str(short), "--out", str(tmp_path / "v"))
    assert "short.parquet: the validation run has 1 samples" in err and not (tmp_path / "v").exists()


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"", "at least one row"),
        (b"a_mm,b_mm,x_mm,y_mm,z_mm,valid_samples\n", "at least one row"),
        (b"a_mm,b_mm,x_mm,y_mm\n0,0,1,2\n", "KeyError"),
        (b"a_mm,b_mm,x_mm,y_mm,z_mm,valid_samples\n0,0,1,two,3,9\n", "ValueError"),
        (b"a_mm,b_mm,x_mm,y_mm,z_mm,valid_samples\n0,0,1,nan,3,9\n", "finite positions"),
        (b"\x93NUMPY\xff\xfe binary", "UnicodeDecodeError"),
    ],
)
def test_a_bad_sweep_csv_is_refused_before_the_experts_are_made(
    tmp_path, capsys, model_file, content, problem
):
    sweep = tmp_path / "sweep.csv"
    sweep.write_bytes(content)
    out = tmp_path / "experts"
    err = refused(
        capsys, "experts", "--model", str(model_file), "--grid", "2", "--sweep", str(sweep), "--out", str(out)
    )
    assert "sweep.csv" in err and problem in err
    assert not out.exists()
