"""Small file helpers shared by every stage: atomic writes so readers never see half a file."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _default_file_mode() -> int:
    """0o666 less the process umask: what ``open()`` would give (mkstemp gives 0o600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    Readers see the old file or the new one, never half a file; on error the temporary
    file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, _default_file_mode())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, fsync'd before the rename."""
    with atomic_path(path) as temporary, open(temporary, "wb") as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())


def write_text_atomic(path: Path, text: str) -> None:
    """Atomic text write (UTF-8)."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, payload: Any) -> None:
    """Atomic JSON write, indented for people who open the file."""
    write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=False) + "\n")


def json_differences(recorded: Any, given_value: Any, name: str) -> list[str]:
    """Dotted names of the fields where two JSON values differ, with both values."""
    if isinstance(recorded, dict) and isinstance(given_value, dict):
        return [
            difference
            for key in sorted(recorded.keys() | given_value.keys())
            for difference in json_differences(recorded.get(key), given_value.get(key), f"{name}.{key}")
        ]
    return [] if recorded == given_value else [f"{name} (run: {recorded!r}, now: {given_value!r})"]


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content, or a note that it is missing."""
    if not Path(path).is_file():
        return "missing"
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
