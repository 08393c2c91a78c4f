"""Checkpoints of a SAC run that resume without unpickling anything.

SB3's ``model.zip`` pickles its classes, spaces, schedules and what changes during a run;
a checkpoint keeps the latter as arrays and JSON (``model_state.npz``) and a resume rebuilds
the former from the run's own options (:func:`load_without_unpickling`). Beside it: the
online replay buffer, the RNG states and the environment's state (:mod:`tdcr.sac.env_state`).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

from tdcr.errors import is_integer, refuse_unknown_keys
from tdcr.io import (
    atomic_path,
    file_digest,
    load_json_object,
    load_plain_torch,
    refused_pickle,
    sync_folder,
    write_json_atomic,
)
from tdcr.sac.callbacks import TrainState, valid_evaluations
from tdcr.sac.env_state import (
    ENV_STATE_FILE,
    EnvStateError,
    load_env_state,
    load_values,
    save_env_state,
    write_state_file,
)

MODEL_STATE_KEYS = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
)
"""Entries of SB3's ``model.zip`` that change during a run and that SB3 pickles: a checkpoint
keeps them in ``model_state.npz`` (arrays + JSON) instead."""
BUFFER_FIELDS = (
    "observations",
    "next_observations",
    "actions",
    "rewards",
    "dones",
    "timeouts",
    "pos",
    "full",
)
"""What a checkpoint keeps of the (online) replay buffer, in ``replay_buffer.npz``."""
STATE_KEYS = ("num_timesteps", "evaluations", "files")
"""The entries of a checkpoint's ``state.json``."""
RNG_KEYS = {"torch", "numpy_keys", "numpy_position", "numpy_has_gauss", "numpy_gauss"}
"""The entries every ``rng.pt`` holds (see :func:`rng_states`)."""
PLAIN_VALUES = (bool, int, float, str, type(None))
"""Values SB3 writes into ``model.zip``'s JSON as they are, never pickled."""


def rng_states(model: SAC | None = None) -> dict[str, Any]:
    """PyTorch's and NumPy's global generators (SB3 samples its replay batches with NumPy's)
    and, given ``model``, its action space's (random actions before ``learning_starts``), as
    plain tensors, numbers and strings so that ``torch.load(weights_only=True)`` reads them."""
    _, keys, position, has_gauss, gauss = np.random.get_state()
    states = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
        "numpy_position": int(position),
        "numpy_has_gauss": int(has_gauss),
        "numpy_gauss": float(gauss),
    }
    if model is not None:
        states["action_space"] = json.dumps(model.action_space.np_random.bit_generator.state)
    return states


def restore_rng_states(states: dict[str, Any], model: SAC | None = None) -> None:
    """Undo :func:`rng_states` (the action space's generator too, given ``model``)."""
    torch.set_rng_state(states["torch"])
    keys = states["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(
        ("MT19937", keys, states["numpy_position"], states["numpy_has_gauss"], states["numpy_gauss"])
    )
    if model is not None and "action_space" in states:
        model.action_space.np_random.bit_generator.state = json.loads(states["action_space"])


CHECKPOINT_FILES = ("model.zip", "model_state.npz", "replay_buffer.npz", "rng.pt", ENV_STATE_FILE)
"""The files of a checkpoint; ``state.json``, written last, records each one's SHA-256 (and
the run's ``run.json``'s)."""
RUN_RECORD = "run.json"


def restart_advice(folder: Path) -> str:
    return f"restore the checkpoint as the run wrote it, or delete {folder} to start the run afresh"


def read_checkpoint_state(folder: Path) -> dict[str, Any]:
    """``state.json`` of the checkpoint in ``folder``, once every file of the checkpoint is
    checked against the digest recorded when it was written: a file that was damaged, edited
    or swapped for another run's is refused (:class:`EnvStateError`), never mended."""
    path = folder / "state.json"
    state = load_json_object(path)
    refuse_unknown_keys(state, STATE_KEYS, f"{path}: unknown keys", EnvStateError)
    digests, evaluations = state.get("files"), state.get("evaluations")
    if digests is None and "num_timesteps" in state:
        raise EnvStateError(
            f"{path}: a checkpoint written before checkpoints recorded their files' digests (an older "
            f"tdcr); it cannot be checked, so it is not resumed: delete {folder} to start the run afresh"
        )
    if not (
        is_integer(state.get("num_timesteps"))
        and valid_evaluations(evaluations)
        and isinstance(digests, dict)
    ):
        raise EnvStateError(
            f"{path}: needs num_timesteps (an integer), evaluations (objects with an integer step and a "
            "finite score_mm and return) and files (the digests of the checkpoint's files): not written "
            f"by this tdcr's checkpoints; {restart_advice(folder)}"
        )
    for name, file in checkpoint_files(folder).items():
        recorded, found = digests.get(name, "missing"), file_digest(file)
        if recorded != found:
            what = "is missing" if found == "missing" else "differs from what the run wrote"
            raise EnvStateError(
                f"{file}: {what} (SHA-256 recorded in {path}: {str(recorded)[:12]}, "
                f"found: {found[:12]}); {restart_advice(folder)}"
            )
    return state


def previous_checkpoint(folder: Path) -> Path:
    """Where the last complete checkpoint waits while the one in ``folder`` is written."""
    return folder.with_name(f"{folder.name}.previous")


def complete_checkpoint(run_folder: Path) -> Path | None:
    """The checkpoint of the run in ``run_folder`` to resume from: ``checkpoint/`` once its
    ``state.json`` (written last) is there; the previous one if a crash interrupted writing it;
    None if the run has neither. A complete checkpoint whose files do not match its digests is
    not passed over for an older one: :func:`read_checkpoint_state` refuses it."""
    folder = Path(run_folder) / "checkpoint"
    for candidate in (folder, previous_checkpoint(folder)):
        if (candidate / "state.json").exists():
            return candidate
    return None


def checkpoint_files(folder: Path) -> dict[str, Path]:
    """The files a checkpoint in ``folder`` vouches for by name: its own and the run's
    ``run.json`` beside it (what the run was started with, which a resume compares)."""
    return {**{name: folder / name for name in CHECKPOINT_FILES}, RUN_RECORD: folder.parent / RUN_RECORD}


def pickled_entries(model_zip: Path) -> list[str]:
    """Keys of SB3's ``data`` document in ``model_zip`` that SB3 would unpickle on load."""
    try:
        with zipfile.ZipFile(model_zip) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise EnvStateError(f"{model_zip}: not a readable SB3 model ({error})") from error
    if not isinstance(data, dict):
        raise EnvStateError(f"{model_zip}: not an SB3 model (its data is not a JSON object)")
    return [key for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value]


def load_without_unpickling(model_zip: Path, template: SAC, model_state: dict[str, Any]) -> SAC:
    """The model in ``model_zip``, loaded without running any pickle: every entry SB3 pickled
    is replaced (SB3's ``custom_objects``) by the fresh ``template``'s (classes, spaces,
    schedules: built from the run's own options) or by ``model_state``'s (what changes
    during a run); the networks and optimisers are read with ``torch.load(weights_only=True)``."""
    pickled = pickled_entries(model_zip)
    plain = sorted(
        key
        for key in pickled
        if key not in MODEL_STATE_KEYS and isinstance(getattr(template, key, None), PLAIN_VALUES)
    )
    if plain:
        raise EnvStateError(
            f"{model_zip}: holds pickled entries {plain} that SB3 stores as plain values; it was not "
            f"written by this tdcr's checkpoints: {restart_advice(model_zip.parent)}"
        )
    replacements = {
        key: model_state[key] if key in MODEL_STATE_KEYS else getattr(template, key)
        for key in pickled
        if key in model_state or (key not in MODEL_STATE_KEYS and hasattr(template, key))
    }
    unknown = sorted(set(pickled) - replacements.keys())
    if unknown:
        raise EnvStateError(
            f"{model_zip}: holds pickled entries {unknown} that a resume does not rebuild; it was not "
            f"written by this tdcr's checkpoints: {restart_advice(model_zip.parent)}"
        )
    try:
        return type(template).load(model_zip, custom_objects=replacements, device="cpu")
    except pickle.UnpicklingError as error:
        raise refused_pickle(model_zip, error, restart_advice(model_zip.parent), EnvStateError) from None


def restore_replay_buffer(buffer, saved: dict[str, Any], path: Path) -> None:
    """Fill the fresh ``buffer`` with the arrays saved in ``path`` (shapes must match)."""
    for name in BUFFER_FIELDS:
        value, current = saved.get(name) if isinstance(saved, dict) else None, getattr(buffer, name)
        if isinstance(current, np.ndarray):
            if (
                not isinstance(value, np.ndarray)
                or value.shape != current.shape
                or value.dtype != current.dtype
            ):
                raise EnvStateError(
                    f"{path}: {name} is {getattr(value, 'shape', value)!r}, this run's buffer has shape "
                    f"{current.shape} ({current.dtype}); resume with the options the run was started with"
                )
        elif type(value) is not type(current):
            raise EnvStateError(f"{path}: {name} is {value!r}, expected a {type(current).__name__}")
        setattr(buffer, name, value)


class CheckpointCallback(BaseCallback):
    """Every ``every`` steps, once the step's transition is stored and its gradient steps are
    done (at the start of the next rollout), writes atomically into ``folder``: the model
    (+ optimisers, entropy coefficient, counters; ``model.zip``), what of it changes during
    the run (the last observation, episode statistics; ``model_state.npz``), the replay
    buffer (``replay_buffer.npz``), the RNG states (``rng.pt``), the environment's state
    (``environment.npz``) and the run state (``state.json``).

    Nothing of a checkpoint is unpickled on resume (:meth:`load`): the npz files are read with
    ``allow_pickle=False``, ``rng.pt`` and the networks with ``torch.load(weights_only=True)``,
    and the entries SB3 pickles into ``model.zip`` are rebuilt from the run's own options.
    The environment (every wrapper, the task, the backend and its plant: the twin's physics,
    creep and tracker generator included) is saved as arrays and JSON
    (:mod:`tdcr.sac.env_state`) when it can be; one that cannot (a bench behind a socket)
    is reset on resume instead.
    """

    def __init__(self, folder: Path, every: int, state: TrainState) -> None:
        super().__init__()
        self.folder, self.every, self.state = folder, every, state
        self._started_at = 0

    def save(self) -> None:
        """Write a complete checkpoint: the last complete one is kept beside it
        (``checkpoint.previous``) until this one's ``state.json``, written last, is in place,
        so a crash while writing leaves one to resume from (:func:`complete_checkpoint`)."""
        previous = previous_checkpoint(self.folder)
        if (self.folder / "state.json").exists():
            shutil.rmtree(previous, ignore_errors=True)
            os.replace(self.folder, previous)
            sync_folder(self.folder.parent)  # the swap on disk before the new files are
        elif self.folder.exists():  # a checkpoint a crash left half-written
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        with atomic_path(self.folder / "model.zip") as temporary:
            self.model.save(temporary)
        write_state_file(
            self.folder / "model_state.npz", {k: getattr(self.model, k) for k in MODEL_STATE_KEYS}
        )
        buffer = self.model.replay_buffer
        write_state_file(
            self.folder / "replay_buffer.npz", {name: getattr(buffer, name) for name in BUFFER_FIELDS}
        )
        with atomic_path(self.folder / "rng.pt") as temporary:
            torch.save(rng_states(self.model), temporary)
        self._save_environment()
        write_json_atomic(
            self.folder / "state.json",
            {
                "num_timesteps": int(self.model.num_timesteps),
                "evaluations": self.state.evaluations,
                "files": {name: file_digest(path) for name, path in checkpoint_files(self.folder).items()},
            },
        )
        shutil.rmtree(previous, ignore_errors=True)

    def _save_environment(self) -> None:
        """Save the training envs' state, or remove a stale one if they cannot be saved."""
        path = self.folder / ENV_STATE_FILE
        if not save_env_state(self.training_env.envs, path):
            path.unlink(missing_ok=True)

    @staticmethod
    def load(folder: Path, env: gym.Env, template: SAC) -> tuple[SAC, dict[str, Any]]:
        """The model checkpointed in ``folder`` (``template``: a fresh model of the run's
        options, for what SB3 would unpickle), set to continue on ``env`` where it stopped:
        replay buffer, RNG states and the environment's state restored in place (the
        evaluator shares the backend); without a saved state ``env`` is reset when training
        continues. Returns it with the checkpoint's ``state.json``. A file that is not what
        the run wrote, or does not fit, gives :class:`EnvStateError` (one line)."""
        state = read_checkpoint_state(folder)
        model_state = load_values(folder / "model_state.npz")
        if not isinstance(model_state, dict):
            raise EnvStateError(
                f"{folder / 'model_state.npz'}: holds no model state; {restart_advice(folder)}"
            )
        model = load_without_unpickling(folder / "model.zip", template, model_state)
        saved = folder / ENV_STATE_FILE
        model.set_env(env, force_reset=not saved.exists())
        if saved.exists():
            load_env_state(model.get_env().envs, saved)
        restore_replay_buffer(
            model.replay_buffer, load_values(folder / "replay_buffer.npz"), folder / "replay_buffer.npz"
        )
        rng = load_plain_torch(folder / "rng.pt", "RNG state file", restart_advice(folder), EnvStateError)
        if not isinstance(rng, dict) or not rng.keys() >= RNG_KEYS:
            raise EnvStateError(f"{folder / 'rng.pt'}: holds no RNG states; {restart_advice(folder)}")
        restore_rng_states(rng, model)
        return model, state

    def _on_training_start(self) -> None:
        self._started_at = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        steps = self.model.num_timesteps
        if self.every and steps % self.every == 0 and steps > self._started_at:
            self.save()

    def _on_step(self) -> bool:
        return True
