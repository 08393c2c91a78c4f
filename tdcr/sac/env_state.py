"""The training environment's state as arrays and JSON: saved in checkpoints, restored on resume.

A checkpoint must let a resumed run on the twin or the model continue bit for bit where the
killed one stopped: every wrapper's counters, the episode step and frames, the task, the
backend, the safety layer, and the twin's physics (MuJoCo's integration state from
``mj_getState``, the model fields the twin changes at run time), creep, and every random
generator (``bit_generator.state``). A pickle would hold all that but runs code when read,
so this format cannot: one ``.npz`` file of plain numeric arrays, read with
``allow_pickle=False``, and one JSON document describing the object graph.

Saving walks the live env's attributes. Code and constants are not saved (functions,
spaces, the env spec, policy networks, which the resumed run rebuilds from its own options);
frozen dataclasses (configs) are saved to be *compared*: a resume whose env was built with
another config is refused. Anything else that is not numbers, strings, arrays, containers,
generators or plain objects (a socket of a bench bridge) makes the env not saveable: the
checkpoint then has no env state and the resumed run starts a fresh episode.

Restoring writes the values into the live env built by the resumed run, object by object,
in place (the evaluator shares the backend, so it stays the same object). It creates no
object of a class named in the file: an object must already be there, of the class the
file says, and only values (numbers, strings, arrays, containers, generator states) are
assigned. A file that does not fit gives :class:`EnvStateError` with one line.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import io
import json
import types
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.registration import EnvSpec

from tdcr.errors import TdcrError
from tdcr.io import write_bytes_atomic

ENV_STATE_FILE = "environment.npz"
"""Name of the env state in a checkpoint folder."""
FORMAT = "tdcr-env-state"
VERSION = 1
_DOCUMENT = "state.json"
"""Name of the (uint8-encoded) JSON document inside the npz file."""
_BIT_GENERATORS = {
    name: getattr(np.random, name) for name in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
}
_CODE_AND_CONSTANTS = (
    types.FunctionType,
    types.MethodType,
    types.BuiltinFunctionType,
    functools.partial,
    type,
    gym.Space,
    EnvSpec,
    torch.nn.Module,
    torch.Tensor,
)
"""Not saved: code, spaces, the env spec and network weights (a resumed run rebuilds them)."""


_ADVICE = "delete the checkpoint (or the file) to start afresh"
_SAME_OPTIONS = "resume with the options the run was started with"


class EnvStateError(TdcrError):
    """An env-state file that is corrupt, not ours, or for another env (one line on the CLI)."""


class UnsupportedState(TypeError):
    """The env holds something this format cannot save (e.g. a bench's socket)."""


class _Encoder:
    """Object graph → JSON tree + arrays; shared objects are saved once and referenced."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self._seen: dict[int, str] = {}
        self._alive: list[Any] = []
        """Everything encoded, kept alive so that no id in ``_seen`` is reused meanwhile."""

    def encode(self, value: Any, path: str) -> Any:
        if value is None or isinstance(value, bool | int | float | str):
            return value
        if isinstance(value, np.generic):
            return {"__scalar__": value.dtype.str, "value": value.item()}
        if id(value) in self._seen:
            return {"__ref__": self._seen[id(value)]}
        self._seen[id(value)] = path
        self._alive.append(value)
        if isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise UnsupportedState(f"{path}: an object array")
            key = f"a{len(self.arrays)}"
            self.arrays[key] = value
            return {"__array__": key}
        if isinstance(value, np.random.Generator):
            return {"__generator__": value.bit_generator.state}
        if isinstance(value, collections.Counter):
            return {"__counter__": [[self.encode(k, path), n] for k, n in value.items()]}
        if isinstance(value, dict):
            items = [
                [self.encode(k, f"{path}.key"), self.encode(v, f"{path}[{k!r}]")] for k, v in value.items()
            ]
            return {"__dict__": items}
        if isinstance(value, list | tuple | collections.deque):
            kind = {list: "__list__", tuple: "__tuple__", collections.deque: "__deque__"}[type(value)]
            encoded = {kind: [self.encode(v, f"{path}[{i}]") for i, v in enumerate(value)]}
            if isinstance(value, collections.deque):
                encoded["maxlen"] = value.maxlen
            return encoded
        if dataclasses.is_dataclass(value) and type(value).__dataclass_params__.frozen:
            fields = {
                f.name: self.encode(getattr(value, f.name), f"{path}.{f.name}")
                for f in dataclasses.fields(value)
            }
            return {"__frozen__": type(value).__qualname__, "fields": fields}
        if hasattr(value, "__dict__") and type(value).__module__.startswith(
            ("tdcr.", "gymnasium.", "stable_baselines3.")
        ):
            return self._object(value, path)
        raise UnsupportedState(f"{path}: a {type(value).__module__}.{type(value).__qualname__}")

    def _object(self, value: Any, path: str) -> dict:
        attributes = {}
        physics = getattr(value, "physics_state", None)
        skipped = set(getattr(value, "physics_attributes", ()))
        for name, attribute in vars(value).items():
            if name in skipped or isinstance(attribute, _CODE_AND_CONSTANTS):
                continue
            attributes[name] = self.encode(attribute, f"{path}.{name}")
        encoded: dict[str, Any] = {"__object__": type(value).__qualname__, "attributes": attributes}
        if physics is not None:
            encoded["physics"] = self.encode(physics(), f"{path}.physics")
        return encoded


def write_state_file(path: Path, content: Any) -> None:
    """Write ``content`` (an object graph :class:`_Encoder` can save) to ``path`` atomically.

    Raises :class:`UnsupportedState` (nothing written) if it holds something else."""
    encoder = _Encoder()
    tree = encoder.encode(content, "content")
    document = json.dumps({"format": FORMAT, "version": VERSION, "content": tree})
    buffer = io.BytesIO()
    np.savez(buffer, **encoder.arrays, **{_DOCUMENT: np.frombuffer(document.encode(), dtype=np.uint8)})
    write_bytes_atomic(Path(path), buffer.getvalue())


def save_env_state(envs: list[gym.Env], path: Path) -> bool:
    """Write ``envs``' state to ``path``; False (nothing written) if they hold something this
    format cannot save."""
    try:
        write_state_file(path, list(envs))
    except UnsupportedState:
        return False
    return True


class _Decoder:
    """JSON tree + arrays → values written into the live objects."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.arrays = arrays
        self._restored: dict[str, Any] = {}

    def restore(self, live: Any, saved: Any, path: str) -> Any:
        if saved is None or isinstance(saved, bool | int | float | str):
            return saved
        if not isinstance(saved, dict) or len(saved) == 0:
            raise EnvStateError(f"{path}: unexpected entry {str(saved)[:60]!r}")
        kind = next(iter(saved))
        if kind == "__ref__":
            if saved["__ref__"] not in self._restored:
                raise EnvStateError(
                    f"{path}: reference to {saved['__ref__']!r}, which comes later or not at all"
                )
            return self._restored[saved["__ref__"]]
        if kind == "__scalar__":
            return np.dtype(saved["__scalar__"]).type(saved["value"])
        value = self._restore(kind, live, saved, path)
        self._restored[path] = value
        return value

    def _restore(self, kind: str, live: Any, saved: dict, path: str) -> Any:
        if kind == "__array__":
            if saved["__array__"] not in self.arrays:
                raise EnvStateError(f"{path}: array {saved['__array__']!r} is missing")
            return self.arrays[saved["__array__"]].copy()
        if kind == "__generator__":
            return self._generator(live, saved["__generator__"], path)
        if kind == "__counter__":
            return collections.Counter({self.restore(None, k, path): n for k, n in saved["__counter__"]})
        if kind == "__dict__":
            old = live if isinstance(live, dict) else {}
            pairs = [(self.restore(None, k, f"{path}.key"), v) for k, v in saved["__dict__"]]
            return {k: self.restore(old.get(k), v, f"{path}[{k!r}]") for k, v in pairs}
        if kind in ("__list__", "__tuple__", "__deque__"):
            items = saved[kind]
            old = (
                list(live)
                if isinstance(live, list | tuple | collections.deque) and len(live) == len(items)
                else []
            )
            values = [self.restore(old[i] if old else None, v, f"{path}[{i}]") for i, v in enumerate(items)]
            if kind == "__deque__":
                return collections.deque(values, maxlen=saved["maxlen"])
            return values if kind == "__list__" else tuple(values)
        if kind == "__frozen__":
            return self._frozen(live, saved, path)
        if kind == "__object__":
            return self._object(live, saved, path)
        raise EnvStateError(f"{path}: unknown entry kind {kind!r}")

    @staticmethod
    def _generator(live: Any, state: dict, path: str) -> np.random.Generator:
        name = state.get("bit_generator") if isinstance(state, dict) else None
        if name not in _BIT_GENERATORS:
            raise EnvStateError(f"{path}: unknown bit generator {name!r}")
        generator = (
            live if isinstance(live, np.random.Generator) else np.random.Generator(_BIT_GENERATORS[name]())
        )
        generator.bit_generator.state = state
        return generator

    def _frozen(self, live: Any, saved: dict, path: str) -> Any:
        """A config or other frozen value: it must equal the live one (it is never rebuilt)."""
        if type(live).__qualname__ != saved["__frozen__"]:
            raise EnvStateError(
                f"{path}: the checkpoint's env has a {saved['__frozen__']} here, "
                f"this run's a {type(live).__qualname__}; {_SAME_OPTIONS}"
            )
        for name, value in saved["fields"].items():
            current = getattr(live, name, None)
            restored = self.restore(current, value, f"{path}.{name}")
            if not _equal(current, restored):
                raise EnvStateError(
                    f"{path}.{name}: the checkpoint's env had {_short(restored)}, "
                    f"this run's has {_short(current)}; {_SAME_OPTIONS}"
                )
        return live

    def _object(self, live: Any, saved: dict, path: str) -> Any:
        if live is None or type(live).__qualname__ != saved["__object__"]:
            raise EnvStateError(
                f"{path}: the checkpoint's env has a {saved['__object__']} here, "
                f"this run's a {type(live).__qualname__}; {_SAME_OPTIONS}"
            )
        self._restored[path] = live
        for name, value in saved["attributes"].items():
            declared = getattr(type(live), name, None)
            if name.startswith("__") or callable(declared) or isinstance(declared, property):
                raise EnvStateError(f"{path}.{name}: not a value attribute of {type(live).__qualname__}")
            setattr(live, name, self.restore(getattr(live, name, None), value, f"{path}.{name}"))
        if "physics" in saved:
            live.restore_physics_state(self.restore(None, saved["physics"], f"{path}.physics"))
        return live


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def read_state_file(path: Path) -> tuple[Any, dict[str, np.ndarray]]:
    """The JSON tree and the arrays of a state file; :class:`EnvStateError` if it is not one
    (nothing in it is executed: arrays are read with ``allow_pickle=False``)."""
    try:
        with np.load(Path(path), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise EnvStateError(f"{path}: not a readable state file ({error}); {_ADVICE}") from error
    raw = arrays.pop(_DOCUMENT, None)
    try:
        document = json.loads(raw.tobytes().decode()) if raw is not None and raw.dtype == np.uint8 else None
    except (UnicodeDecodeError, json.JSONDecodeError):
        document = None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise EnvStateError(f"{path}: not a tdcr state file (no {FORMAT} document); {_ADVICE}")
    if document.get("version") != VERSION:
        raise EnvStateError(
            f"{path}: state format version {document.get('version')!r}, this tdcr reads {VERSION}"
        )
    return document.get("content"), arrays


def _restored(path: Path, live: Any, tree: Any, arrays: dict[str, np.ndarray]) -> Any:
    try:
        return _Decoder(arrays).restore(live, tree, "content")
    except EnvStateError as error:
        raise EnvStateError(f"{path}: {error}") from error
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise EnvStateError(
            f"{path}: does not fit this run ({type(error).__name__}: {error}); {_ADVICE}"
        ) from error


def load_values(path: Path) -> Any:
    """The plain values (numbers, strings, arrays, containers) saved with :func:`write_state_file`."""
    return _restored(path, None, *read_state_file(path))


def load_env_state(envs: list[gym.Env], path: Path) -> None:
    """Write the state saved at ``path`` into the live ``envs`` (see the module docstring)."""
    tree, arrays = read_state_file(path)
    count = len(tree.get("__list__", ())) if isinstance(tree, dict) else 0
    if count != len(envs):
        raise EnvStateError(f"{path}: holds the state of {count} envs, this run has {len(envs)}")
    _restored(path, list(envs), tree, arrays)
