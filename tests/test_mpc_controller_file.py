"""MPC as a controller file (tdcr.control.controller_file): written, read back, refused when it
does not fit, and run as the residual base of SAC and by ``tdcr evaluate``."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from tdcr.cli import main
from tdcr.control import MpcConfig, MpcController
from tdcr.control.controller_file import load_mpc_controller, save_mpc_controller
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.envs.evaluation import goal_evaluator
from tdcr.errors import TdcrError
from tdcr.policies.mpc import export_mpc
from tdcr.policies.policy_file import PolicyFile, check_controller, load_controller, save_actor_of
from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
from tdcr.sac.learner import train_sac
from tdcr.sysid.narx import NarxModel, NarxStructure, NarxWeights
from tdcr.sysid.synthetic import linear_narx

GOAL = np.array([35.0, -17.5, -180.0])
"""Inside the linear model's reachable plane z = −180 mm: MPC settles on it."""
SETTINGS = MpcConfig(horizon=4, iterations=3)
RESOLVED = replace(SETTINGS, tracking_weights=(1.0, 1.0, 0.2))
"""SETTINGS as a controller of the x, y, z model holds them: its default weights resolved."""


@pytest.fixture
def model_path(tmp_path):
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    return path


def observations_of_an_episode(steps: int = 30) -> list[np.ndarray]:
    """The observations of one episode of random actions on the linear model."""
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL))
    observation, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    seen = [observation]
    for _ in range(steps - 1):
        observation, *_ = env.step(rng.uniform(-1, 1, 2))
        seen.append(observation)
    return seen


def test_a_controller_file_reloads_a_controller_that_acts_identically(tmp_path, model_path):
    original = MpcController(linear_narx(), SETTINGS)
    path = save_mpc_controller(tmp_path / "mpc.json", model_path, original)
    loaded = load_controller(path)
    assert isinstance(loaded, MpcController) and loaded.config == original.config == RESOLVED
    for observation in observations_of_an_episode():  # stateful: the whole history must agree
        np.testing.assert_array_equal(loaded(observation), original(observation))


def test_a_changed_model_a_foreign_file_and_unknown_settings_are_refused(tmp_path, model_path):
    path = save_mpc_controller(tmp_path / "mpc.json", model_path, MpcController(linear_narx(), SETTINGS))
    payload = json.loads(path.read_text())
    payload["config"]["horizn"] = 3
    (tmp_path / "typo.json").write_text(json.dumps(payload))
    with pytest.raises(TdcrError, match=r"unknown MPC setting\(s\) \['horizn'\]"):
        load_mpc_controller(tmp_path / "typo.json")
    (tmp_path / "other.json").write_text(json.dumps({"sac": {}}))
    with pytest.raises(TdcrError, match=r"not a controller file.*tdcr mpc export"):
        load_mpc_controller(tmp_path / "other.json")
    with pytest.raises(TdcrError, match=r"must end in \.json"):
        save_mpc_controller(tmp_path / "mpc.pt", model_path, MpcController(linear_narx(), SETTINGS))
    linear_narx(pole=0.5).save(model_path)  # retrained under the same name
    with pytest.raises(TdcrError, match="has changed since the controller was exported"):
        load_mpc_controller(path)


def test_a_controller_exported_for_another_backend_is_refused(tmp_path, model_path):
    path = export_mpc(model_path, SETTINGS, tmp_path / "mpc.json", backend="model")
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL))
    check_controller(load_controller(path), env, "mpc.json")  # made for it: accepted
    delayed = ReachEnv(NarxBackend(linear_narx(), action_delay_steps=1), LocalTask(GOAL))
    with pytest.raises(TdcrError, match=r"exported for another backend \(action delay 0 ≠ 1 steps\)"):
        check_controller(load_controller(path), delayed, "mpc.json")
    base = linear_narx()
    structure = NarxStructure(
        input_delays=(1, 2, 3), feedback_delays=(1, 2, 3), hidden=8, n_inputs=2, n_outputs=3
    )
    deeper = NarxModel(structure, base.normaliser, NarxWeights.initial(structure, np.random.default_rng(0)))
    deeper.save(tmp_path / "deeper.npz")
    path = export_mpc(tmp_path / "deeper.npz", SETTINGS, tmp_path / "deeper.json", backend="model")
    short = ReachEnv(NarxBackend(deeper), LocalTask(GOAL), history=2)  # it predicts from 3 readings
    with pytest.raises(TdcrError, match="needs 3 observed frames; the environment stacks 2"):
        check_controller(load_controller(path), short, "deeper.json")


def test_residual_sac_on_mpc_starts_as_mpc_and_deploys_mpc_plus_its_correction(tmp_path, model_path):
    path = export_mpc(model_path, SETTINGS, tmp_path / "mpc.json", backend="model")
    backend = NarxBackend(linear_narx())
    evaluator = goal_evaluator(backend, GOAL)
    warm = WarmStartConfig(guide="residual", residual_scale=0.1, critic_only_steps=300)
    env = ReachEnv(NarxBackend(linear_narx()), LocalTask(GOAL))
    result = train_sac(
        env, evaluator, SacRun(SacConfig(seed=0), 200, [0, 200], warm, guide=path), tmp_path / "run"
    )
    alone = evaluator(load_controller(path))
    # The residual agent's mean correction starts at 0 and the actor does not learn in the
    # critic-only steps: both evaluations are MPC's own, to the bit.
    assert [e["score_mm"] for e in result.state.evaluations] == [alone["score_mm"]] * 2
    assert alone["score_mm"] < 0.05  # the goal is reachable on the model MPC predicts with
    with torch.no_grad():  # a non-zero correction, then its policy file
        result.model.actor.mu.bias.fill_(0.7)
    policy_path = save_actor_of(
        result.model, tmp_path / "policy.pt", {"residual_of": {"guide": str(path), "scale": 0.1}}
    )
    deployed, guide = PolicyFile(policy_path), load_controller(path)
    for observation in observations_of_an_episode():
        correction = result.model.predict(observation, deterministic=True)[0]
        expected = np.clip(guide(observation) + 0.1 * correction, -1, 1)
        np.testing.assert_allclose(deployed(observation), expected, atol=1e-6)
        assert np.all(np.abs(correction) > 0.5)


@pytest.mark.slow
def test_cli_exports_mpc_and_evaluates_and_trains_with_the_controller_file(tmp_path, capsys, model_path):
    out = tmp_path / "mpc"
    export = ["mpc", "export", "--model", str(model_path), "--horizon", "4", "--iterations", "3"]
    assert main([*export, "--out", str(out), "--json"]) == 0
    path = json.loads(capsys.readouterr().out)["controller"]
    assert load_mpc_controller(path).config == RESOLVED
    assert main([*export, "--out", str(out)]) == 2  # not overwritten without --force
    assert "--force" in capsys.readouterr().err
    spec = ["--backend", "model", "--model", str(model_path), "--task", "local"]
    assert main(["evaluate", path, *spec, "--out", str(tmp_path / "eval"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steady_state_error_mm"] < 0.05
    warm = tmp_path / "warm.json"
    warm.write_text(json.dumps({"guide": "residual", "critic_only_steps": 300}))
    train = ["train", *spec, "--guide", path, "--warm-start", str(warm), "--steps", "200"]
    assert main([*train, "--evaluations", "2", "--out", str(tmp_path / "run"), "--json"]) == 0
    trained = json.loads(capsys.readouterr().out)
    assert trained["initial_score_mm"] == trained["final_score_mm"] < 0.05
    # exported for the plant (one step of action delay), refused on the model before a run starts
    assert main([*export, "--backend", "plant", "--out", str(tmp_path / "plant")]) == 0
    capsys.readouterr()
    plant_controller = str(tmp_path / "plant" / "mpc_controller.json")
    other = ["train", *spec, "--guide", plant_controller, "--warm-start", str(warm), "--steps", "200"]
    assert main([*other, "--out", str(tmp_path / "refused")]) == 2
    assert "exported for another backend (action delay 1 ≠ 0 steps" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()
