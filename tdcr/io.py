"""Small file helpers shared by every stage: atomic writes so readers never see half a file."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tdcr.errors import TdcrError


def _default_file_mode() -> int:
    """0o666 less the process umask: what ``open()`` would give (mkstemp gives 0o600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    Readers see the old file or the new one, never half a file, also after a power loss (the
    file and then its folder are fsync'd); on error the temporary file is removed and
    ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, _default_file_mode())
        with open(temporary, "rb") as written:  # on disk before the rename makes it the file
            os.fsync(written.fileno())
        os.replace(temporary, path)
        sync_folder(path.parent)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def sync_folder(folder: Path) -> None:
    """fsync a folder, so that the renames in it survive a power loss, not only a kill."""
    handle = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, fsync'd before the rename."""
    with atomic_path(path) as temporary, open(temporary, "wb") as stream:
        stream.write(data)


def write_text_atomic(path: Path, text: str) -> None:
    """Atomic text write (UTF-8)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, payload: Any) -> None:
    """Atomic JSON write, indented for people who open the file."""
    write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=False) + "\n")


def load_json_object(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; a file that is not one is refused with its name."""
    try:
        data = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise TdcrError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise TdcrError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def json_differences(recorded: Any, given_value: Any, name: str) -> list[str]:
    """Dotted names of the fields where two JSON values differ, with both values."""
    if isinstance(recorded, dict) and isinstance(given_value, dict):
        return [
            difference
            for key in sorted(recorded.keys() | given_value.keys())
            for difference in json_differences(recorded.get(key), given_value.get(key), f"{name}.{key}")
        ]
    return [] if recorded == given_value else [f"{name} (run: {recorded!r}, now: {given_value!r})"]


def with_defaults(recorded: Any, defaults: Any) -> Any:
    """``recorded`` (a run's record) with every field it lacks, at any depth, filled from
    ``defaults``: a config field added to tdcr after the run started counts as its default,
    the behaviour the run had. The one rule for comparing a run with a resume of it."""
    if not (isinstance(recorded, dict) and isinstance(defaults, dict)):
        return recorded
    filled = json.loads(json.dumps({key: value for key, value in defaults.items() if key not in recorded}))
    return {**filled, **{key: with_defaults(value, defaults.get(key)) for key, value in recorded.items()}}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content, or a note that it is missing."""
    if not Path(path).is_file():
        return "missing"
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_npz(
    path: Path, names: tuple[str, ...], what: str, remedy: str, error: type[TdcrError] = TdcrError
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays ``names`` of a NumPy ``.npz`` file that tdcr wrote, and its JSON ``meta`` object.

    Loaded with ``allow_pickle=False``: an object array (a pickle) is refused like an empty,
    truncated or foreign file, and so is an archive that misses one of ``names`` and ``meta``
    or holds others, each with ``error("{path}: ...; {remedy}")``, ``what`` naming the kind
    of file. A missing file raises ``FileNotFoundError`` as it is."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            if not isinstance(archive, np.lib.npyio.NpzFile):
                raise ValueError("a single array, not an .npz archive")
            arrays = {name: archive[name] for name in archive.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as problem:
        raise error(
            f"{path}: not a readable {what} ({type(problem).__name__}: {problem}); {remedy}"
        ) from None
    expected = {*names, "meta"}
    missing, unknown = sorted(expected - arrays.keys()), sorted(arrays.keys() - expected)
    if missing or unknown:
        found = f"misses {missing}" if missing else f"has unknown arrays {unknown}"
        raise error(f"{path}: {what} {found} (expected {sorted(expected)}); {remedy}")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as problem:
        raise error(f"{path}: metadata is not JSON ({problem}); {remedy}") from None
    if not isinstance(meta, dict):
        raise error(f"{path}: metadata is a JSON {type(meta).__name__}, not an object; {remedy}")
    return arrays, meta


def check_finite_arrays(
    path: Path, arrays: dict[str, np.ndarray], error: type[TdcrError] = TdcrError
) -> None:
    """Refuse an array that is not real numbers or holds NaN or inf, naming it."""
    for name, array in arrays.items():
        if array.dtype.kind not in "fiu":
            raise error(f"{path}: {name} has dtype {array.dtype}, not real numbers")
        if not np.all(np.isfinite(array)):
            count = int(np.sum(~np.isfinite(array)))
            raise error(f"{path}: {name} is not finite ({count} NaN or inf values)")


def first_line(problem: BaseException) -> str:
    """An exception's message cut to one line: the line that names the problem when the
    message has several (PyTorch's refusal of a pickle spans six, most of them advice: the
    line naming the unsupported global, without the advice after it)."""
    lines = [line.strip() for line in str(problem).splitlines() if line.strip()]
    unsupported = [line.split(". ")[0] for line in lines if "unsupported" in line.lower()]
    named = [line for line in lines if "error" in line.lower()]
    return (unsupported or named or lines or [type(problem).__name__])[0]


def refused_pickle(
    path: Path, problem: pickle.UnpicklingError, remedy: str, error: type[TdcrError] = TdcrError
) -> TdcrError:
    """The one-line error for a file whose pickle PyTorch refused to run (``weights_only``)."""
    return error(
        f"{path}: holds objects that are not plain data, refused without running them "
        f"({first_line(problem)}); {remedy}"
    )


def load_plain_torch(path: Path, what: str, remedy: str, error: type[TdcrError] = TdcrError) -> Any:
    """``torch.load(path, weights_only=True)``: tensors, numbers, strings and containers only,
    so loading never runs code. A pickle of anything else is refused unrun, and any other
    unreadable file too, as ``error`` in one line naming ``path``; ``what`` names the kind of
    file and ``remedy`` what to do."""
    import torch  # here, not at the top: the plant and system identification never need PyTorch

    try:
        return torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except pickle.UnpicklingError as problem:
        raise refused_pickle(path, problem, remedy, error) from None
    except Exception as problem:  # torch raises many types for a damaged file
        raise error(
            f"{path}: not a readable {what} ({type(problem).__name__}: {first_line(problem)}); {remedy}"
        ) from None
