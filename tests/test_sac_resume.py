"""Resuming SAC from a checkpoint: bit-exact against the uninterrupted run."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CHECKPOINTED_RUN, LOCAL_GOAL

from tdcr.policies.setup import RunSpec, assemble
from tdcr.sac.config import SacConfig, SacRun
from tdcr.sac.env_state import EnvStateError, load_env_state, save_env_state
from tdcr.sac.learner import TrainResult, train_sac
from tdcr.sysid.synthetic import linear_narx

TOTAL, CHECKPOINT = 350, 250
"""The checkpoint falls 50 steps into the second 200-step episode, before learning starts."""
CONFIG = SacConfig(seed=4, learning_starts=260)
SCHEDULE = [0, 200, TOTAL]


def train(spec: RunSpec, folder, resume: bool = False) -> TrainResult:
    """A run on a freshly assembled env, as a new process would build it."""
    assembled = assemble(spec)
    run = SacRun(CONFIG, TOTAL, SCHEDULE)
    return train_sac(
        assembled.env, assembled.evaluator, run, folder, checkpoint_every=CHECKPOINT, resume=resume
    )


def assert_same_state(first, second) -> None:
    """Equal nested dicts/lists of tensors and numbers, bit for bit."""
    if isinstance(first, dict):
        assert first.keys() == second.keys()
        for key in first:
            assert_same_state(first[key], second[key])
    elif isinstance(first, list | tuple):
        assert len(first) == len(second)
        for a, b in zip(first, second, strict=True):
            assert_same_state(a, b)
    elif isinstance(first, torch.Tensor):
        assert torch.equal(first, second)
    else:
        assert first == second


@pytest.fixture(params=["model", "twin"])
def spec(request, tmp_path) -> RunSpec:
    if request.param == "twin":
        return RunSpec(backend="plant")
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    return RunSpec(backend="model", model_path=str(path))


def test_resumed_run_matches_the_uninterrupted_one_bit_for_bit(tmp_path, spec):
    whole = train(spec, tmp_path / "whole")
    assert (tmp_path / "whole" / "checkpoint" / "environment.npz").exists()
    shutil.copytree(tmp_path / "whole" / "checkpoint", tmp_path / "resumed" / "checkpoint")
    # The interrupted run had written its step-350 row after the checkpoint; it is dropped
    # and evaluated again, not repeated.
    for name in ("evaluations.csv", "run.json"):
        shutil.copy(tmp_path / "whole" / name, tmp_path / "resumed" / name)
    resumed = train(spec, tmp_path / "resumed", resume=True)

    assert resumed.model.num_timesteps == whole.model.num_timesteps == TOTAL
    # Networks, optimiser moments, entropy coefficient: identical after 100 resumed steps,
    # 90 of them with gradient updates.
    assert resumed.model._n_updates == whole.model._n_updates == TOTAL - CONFIG.learning_starts
    assert_same_state(resumed.model.get_parameters(), whole.model.get_parameters())
    buffers = resumed.model.replay_buffer, whole.model.replay_buffer
    assert buffers[0].pos == buffers[1].pos == TOTAL
    for name in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(buffers[0], name)[:TOTAL], getattr(buffers[1], name)[:TOTAL])
    assert [e["step"] for e in resumed.state.evaluations] == SCHEDULE
    assert resumed.state.evaluations == whole.state.evaluations
    csv_text = (tmp_path / "whole" / "evaluations.csv").read_text()
    assert (tmp_path / "resumed" / "evaluations.csv").read_text() == csv_text
    assert csv_text.count("\n") == 1 + len(SCHEDULE)  # header and one row per evaluation

    # A checkpoint file that is not what the run wrote is refused, never mended.
    fresh_checkpoint = tmp_path / "fresh" / "checkpoint"
    shutil.copytree(tmp_path / "whole" / "checkpoint", fresh_checkpoint)
    shutil.copy(tmp_path / "whole" / "run.json", tmp_path / "fresh" / "run.json")
    (fresh_checkpoint / "environment.npz").unlink()
    with pytest.raises(EnvStateError, match=r"environment\.npz: is missing \(SHA-256 recorded"):
        train(spec, tmp_path / "fresh", resume=True)
    # A checkpoint written without the env state (an env that cannot be saved, e.g. a bench)
    # resumes with a fresh episode, and diverges from there.
    state = json.loads((fresh_checkpoint / "state.json").read_text())
    state["files"]["environment.npz"] = "missing"
    (fresh_checkpoint / "state.json").write_text(json.dumps(state))
    fresh = train(spec, tmp_path / "fresh", resume=True).model.replay_buffer
    np.testing.assert_array_equal(fresh.observations[:CHECKPOINT], buffers[1].observations[:CHECKPOINT])
    assert not np.array_equal(fresh.observations[CHECKPOINT:TOTAL], buffers[1].observations[CHECKPOINT:TOTAL])


class Payload:
    """Unpickling this creates ``marker``: the proof that a file ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def model_env_state(tmp_path) -> tuple[list, Path]:
    path = tmp_path / "linear.npz"
    linear_narx().save(path)
    envs = [assemble(RunSpec(backend="model", model_path=str(path))).env]
    envs[0].reset(seed=0)
    envs[0].step(np.ones(2))
    assert save_env_state(envs, tmp_path / "environment.npz")
    return envs, tmp_path / "environment.npz"


def crafted_files(tmp_path, marker: Path, good: Path) -> dict[str, Path]:
    """Files an attacker (or a disk) could leave where the env state is read."""
    files = {name: tmp_path / f"{name}.npz" for name in ("pickle", "object_array", "truncated", "foreign")}
    files["pickle"].write_bytes(pickle.dumps(Payload(marker)))
    np.savez(files["object_array"], **{"state.json": np.array([Payload(marker)], dtype=object)})
    files["truncated"].write_bytes(good.read_bytes()[:200])
    with np.load(good) as archive:  # a well-formed file that would replace a method
        arrays = {name: archive[name] for name in archive.files}
    document = json.loads(arrays["state.json"].tobytes())
    document["content"]["__list__"][0]["attributes"]["reset"] = 1
    arrays["state.json"] = np.frombuffer(json.dumps(document).encode(), dtype=np.uint8)
    files["method"] = tmp_path / "method.npz"
    np.savez(files["method"], **arrays)
    np.savez(files["foreign"], **{"state.json": np.frombuffer(b'{"format": "other"}', dtype=np.uint8)})
    return files


def test_a_crafted_or_corrupt_env_state_gives_one_line_and_runs_nothing(tmp_path):
    envs, good = model_env_state(tmp_path)
    marker = tmp_path / "ran"
    for name, path in crafted_files(tmp_path, marker, good).items():
        with pytest.raises(EnvStateError) as raised:
            load_env_state(envs, path)
        message = str(raised.value)
        assert "\n" not in message and str(path) in message, name
        assert not marker.exists(), name
    load_env_state(envs, good)  # the real one still loads


def test_an_env_state_of_another_twin_config_is_refused_naming_the_field(tmp_path):
    from tdcr.envs import LocalTask, PlantBackend, ReachEnv
    from tdcr.plant import MujocoTwin, TwinConfig

    def env(seed: int):
        return ReachEnv(PlantBackend(MujocoTwin(TwinConfig(seed=seed))), LocalTask(np.zeros(3)))

    saved = env(0)
    saved.reset(seed=0)
    assert save_env_state([saved], tmp_path / "environment.npz")
    with pytest.raises(EnvStateError, match=r"config\.seed: the checkpoint's env had 0, this run's has 1"):
        load_env_state([env(1)], tmp_path / "environment.npz")


def test_the_checkpointed_model_loads_without_unpickling(tmp_path):
    import base64
    import zipfile

    from tdcr.sac.checkpoint import MODEL_STATE_KEYS, load_without_unpickling
    from tdcr.sac.config import WarmStartConfig
    from tdcr.sac.learner import build_model

    envs, _ = model_env_state(tmp_path)
    model = build_model(envs[0], SacConfig(seed=0), WarmStartConfig())
    model.save(tmp_path / "model.zip")
    state = {key: getattr(model, key) for key in MODEL_STATE_KEYS}
    marker = tmp_path / "ran"
    payload = {":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}

    def crafted(**entries) -> Path:
        with zipfile.ZipFile(tmp_path / "model.zip") as source:
            data = {**json.loads(source.read("data")), **entries}
            members = {name: source.read(name) for name in source.namelist() if name != "data"}
        path = tmp_path / f"crafted{len(entries)}-{sorted(entries)[0]}.zip"
        with zipfile.ZipFile(path, "w") as target:
            target.writestr("data", json.dumps(data))
            for name, content in members.items():
                target.writestr(name, content)
        return path

    # Every entry SB3 pickled is rebuilt, a poisoned one included: nothing is unpickled ...
    loaded = load_without_unpickling(crafted(_last_obs=payload, lr_schedule=payload), model, state)
    assert not marker.exists()
    assert_same_state(loaded.get_parameters(), model.get_parameters())
    # ... and an entry a resume does not know is refused, not unpickled.
    with pytest.raises(EnvStateError, match=r"pickled entries \['evil'\]"):
        load_without_unpickling(crafted(evil=payload), model, state)
    # ... and so is a pickle where SB3 writes a plain value (it is not replaced by the fresh
    # model's: a tampered step count would restart the run at step 0).
    with pytest.raises(EnvStateError, match=r"pickled entries \['num_timesteps'\] that SB3 stores as plain"):
        load_without_unpickling(crafted(num_timesteps=payload), model, state)
    assert not marker.exists()


def resumable_run(tmp_path: Path) -> list[str]:
    """A 120-step run on the model, checkpointed at step 100; the arguments that resume it."""
    from tdcr.cli import main

    linear_narx().save(tmp_path / "linear.npz")
    (tmp_path / "sac.json").write_text(json.dumps({"buffer_size": 300, "batch_size": 16}))
    files = ["--model", str(tmp_path / "linear.npz"), "--sac-config", str(tmp_path / "sac.json")]
    args = ["train", *files, *CHECKPOINTED_RUN, *LOCAL_GOAL, "--out", str(tmp_path / "run")]
    assert main(args) == 0
    return [*args, "--resume"]


def with_digest_recorded(checkpoint: Path, name: str) -> None:
    """Record ``name``'s present digest in ``state.json``, as if the run had written the file."""
    from tdcr.io import file_digest

    state = json.loads((checkpoint / "state.json").read_text())
    state["files"][name] = file_digest(checkpoint / name)
    (checkpoint / "state.json").write_text(json.dumps(state))


@pytest.mark.parametrize("where", ["rng.pt", "model.zip:policy.pth"])
def test_a_pickle_in_a_checkpoint_is_refused_in_one_line_even_with_its_digest(tmp_path, capsys, where):
    """The digests catch any change; behind them, a pickle that a forger also recorded the
    digest of is still refused unrun, in one line (not PyTorch's six lines of advice)."""
    import io
    import zipfile

    from tdcr.cli import main

    resume = resumable_run(tmp_path)
    checkpoint, marker = tmp_path / "run" / "checkpoint", tmp_path / "ran"
    buffer = io.BytesIO()
    torch.save({"payload": Payload(marker)}, buffer)
    name, _, member = where.partition(":")
    if member:
        with zipfile.ZipFile(checkpoint / name) as source:
            members = {n: source.read(n) for n in source.namelist()}
        members[member] = buffer.getvalue()
        with zipfile.ZipFile(checkpoint / name, "w") as target:
            for entry, content in members.items():
                target.writestr(entry, content)
    else:
        (checkpoint / name).write_bytes(buffer.getvalue())
    with_digest_recorded(checkpoint, name)
    capsys.readouterr()
    assert main(resume) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    assert name in err and "holds objects that are not plain data" in err, err
    assert "Unsupported global" in err and "weights_only=False" not in err, err
    assert not marker.exists()


def test_a_crash_while_a_checkpoint_is_written_resumes_from_the_previous_one(tmp_path, capsys):
    """A checkpoint is complete once its ``state.json`` (written last) is there; until then the
    last complete one waits beside it. A crash between the two leaves a half-written
    ``checkpoint/`` and the complete ``checkpoint.previous/``: the resume takes the latter."""
    from tdcr.cli import main

    resume = resumable_run(tmp_path)
    checkpoint = tmp_path / "run" / "checkpoint"
    checkpoint.rename(tmp_path / "run" / "checkpoint.previous")
    checkpoint.mkdir()
    (checkpoint / "model.zip").write_bytes(b"half a zip")
    capsys.readouterr()
    assert main([*resume, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] == 120
