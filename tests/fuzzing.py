"""The mutations of the input fuzz suite (``tests/test_fuzz_inputs.py``), one table per container.

Each mutation turns a valid file into a damaged one: the bytes (truncated, empty, another
container), a number (NaN, ±inf), an array or list (wrong shape, wrong dtype), the document
(wrong JSON type, a missing or an extra key) or a pickle that would run code: its payload
touches a marker file, so a test can tell that nothing was executed.
"""

from __future__ import annotations

import io
import json
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

MUTATIONS = (
    "truncated",
    "empty",
    "wrong container",
    "NaN",
    "+inf",
    "-inf",
    "wrong shape",
    "wrong dtype",
    "wrong JSON type",
    "missing key",
    "extra key",
    "pickle payload",
)
"""Every mutation the suite knows; a kind lists the ones its container can carry."""
NUMBERS = {"NaN": float("nan"), "+inf": float("inf"), "-inf": float("-inf")}


class Payload:
    """Unpickling this creates ``marker``: the proof that a file ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def other_container() -> bytes:
    """Bytes of a container no tdcr file uses where a command expects another: an .npz
    archive (binary, not UTF-8) for JSON and Parquet, JSON text for binary files."""
    buffer = io.BytesIO()
    np.savez(buffer, data=np.arange(3.0))
    return buffer.getvalue()


def byte_mutation(valid: bytes, mutation: str, binary: bool) -> bytes | None:
    """The mutations that act on a file's bytes alone, or None."""
    if mutation == "truncated":
        return valid[: len(valid) // 2]
    if mutation == "empty":
        return b""
    if mutation == "wrong container":
        return b'{"not": "this kind of file"}\n' if binary else other_container()
    return None


# --- NumPy .npz (model.npz, experts.npz) ------------------------------------------------------
@dataclass(frozen=True)
class NpzKind:
    """Where an .npz kind's content mutations act: ``array`` (a float array, for numbers, shape
    and dtype) and ``required`` (an array to leave out)."""

    array: str
    required: str

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=True)
        if raw is not None:
            return raw
        with np.load(valid) as archive:
            arrays: dict[str, Any] = {name: archive[name] for name in archive.files}
        target = arrays[self.array]
        if mutation in NUMBERS:
            target = target.astype(float).copy()
            target.flat[target.size // 2] = NUMBERS[mutation]
            arrays[self.array] = target
        elif mutation == "wrong shape":
            arrays[self.array] = target[:-1]
        elif mutation == "wrong dtype":
            arrays[self.array] = target.astype(str)
        elif mutation == "wrong JSON type":
            arrays["meta"] = np.array(json.dumps([json.loads(str(arrays["meta"]))]))
        elif mutation == "missing key":
            del arrays[self.required]
        elif mutation == "extra key":
            arrays["unexpected"] = np.zeros(3)
        elif mutation == "pickle payload":
            arrays[self.array] = np.array([Payload(marker)], dtype=object)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        return buffer.getvalue()


# --- JSON documents (configs, controller files, run records) --------------------------------
Key = tuple[str | int, ...]


def _at(document: Any, key: Key) -> tuple[Any, str | int]:
    """The container holding ``key``'s last part, and that part."""
    for part in key[:-1]:
        document = document[part]
    return document, key[-1]


@dataclass(frozen=True)
class JsonKind:
    """Where a JSON kind's mutations act: ``number`` (a numeric field), ``listed`` (a list of
    fixed length, or None) and ``required`` (a key to leave out, or None: every key optional)."""

    number: Key
    listed: Key | None = None
    required: Key | None = None

    def mutations(self) -> tuple[str, ...]:
        absent = {"wrong shape": self.listed, "missing key": self.required}
        return tuple(m for m in MUTATIONS if absent.get(m, True) is not None)

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=False)
        if raw is not None:
            return raw
        if mutation == "pickle payload":
            return pickle.dumps(Payload(marker))
        document = json.loads(valid.read_text())
        if mutation in NUMBERS:
            holder, part = _at(document, self.number)
            holder[part] = NUMBERS[mutation]
        elif mutation == "wrong dtype":
            holder, part = _at(document, self.number)
            holder[part] = "fast"
        elif mutation == "wrong shape":
            holder, part = _at(document, self.listed)
            holder[part] = [*holder[part], holder[part][-1]]
        elif mutation == "wrong JSON type":
            document = [document]
        elif mutation == "missing key":
            holder, part = _at(document, self.required)
            del holder[part]
        elif mutation == "extra key":
            document["unexpected_key"] = 1
        return json.dumps(document).encode()  # NaN and ±inf as JSON's NaN/Infinity tokens


# --- PyTorch files (policy .pt) ------------------------------------------------------------------
@dataclass(frozen=True)
class TorchKind:
    """A ``torch.save`` of a dict: ``tensor`` (a float tensor inside ``state_dict``), ``number``
    (an integer entry) and ``required`` (an entry to leave out)."""

    tensor: str
    number: str
    required: str

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=True)
        if raw is not None:
            return raw
        payload = torch.load(valid, weights_only=True)
        tensors = payload["state_dict"]
        if mutation in NUMBERS:
            tensors[self.tensor] = tensors[self.tensor].clone()
            tensors[self.tensor].view(-1)[0] = NUMBERS[mutation]
        elif mutation == "wrong shape":
            tensors[self.tensor] = tensors[self.tensor][:-1]
        elif mutation == "wrong dtype":
            payload[self.number] = str(payload[self.number])
        elif mutation == "wrong JSON type":
            payload = list(payload.items())
        elif mutation == "missing key":
            del payload[self.required]
        elif mutation == "extra key":
            payload["unexpected"] = 1
        elif mutation == "pickle payload":
            payload["metadata"] = {"note": Payload(marker)}
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        return buffer.getvalue()


# --- Parquet tables (recordings, demonstrations) ---------------------------------------------
@dataclass(frozen=True)
class ParquetKind:
    """A Parquet table with JSON metadata under ``meta_key``: ``column`` (a float column for
    numbers and dtype), ``required`` (a column to leave out); its ``shape`` mutation is
    ``reshape`` (the table → a table of another shape)."""

    column: str
    required: str
    meta_key: bytes
    reshape: Callable[[pa.Table], pa.Table]

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=False)
        if raw is not None:
            return raw
        table = pq.read_table(valid)
        metadata = dict(table.schema.metadata or {})
        index = table.column_names.index(self.column)
        column = table.column(self.column)
        if mutation in NUMBERS:
            values = column.to_pylist()
            values[len(values) // 2] = _with_number(values[len(values) // 2], NUMBERS[mutation])
            table = table.set_column(index, self.column, pa.array(values, type=column.type))
        elif mutation == "wrong shape":
            table = self.reshape(table)
        elif mutation == "wrong dtype":
            table = table.set_column(index, self.column, pa.array([str(v) for v in column.to_pylist()]))
        elif mutation == "wrong JSON type":
            metadata[self.meta_key] = json.dumps([json.loads(metadata[self.meta_key])]).encode()
        elif mutation == "missing key":
            table = table.drop_columns([self.required])
        elif mutation == "extra key":
            table = table.append_column("unexpected", pa.array(np.zeros(len(table))))
        elif mutation == "pickle payload":
            metadata[self.meta_key] = pickle.dumps(Payload(marker))
        buffer = io.BytesIO()
        pq.write_table(table.replace_schema_metadata(metadata), buffer)
        return buffer.getvalue()


def _with_number(value: Any, number: float) -> Any:
    """``value`` (a number or a list of them) with ``number`` in its (first) place."""
    return [number, *value[1:]] if isinstance(value, list) else number


# --- opaque binary files (checkpoint members) ----------------------------------------------
@dataclass(frozen=True)
class ByteKind:
    """A file whose content the suite does not parse (a checkpoint's zip, npz or .pt files:
    any change must be refused, whatever it is): byte mutations and a pickle in its place."""

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=True)
        if raw is not None:
            return raw
        buffer = io.BytesIO()
        torch.save({"payload": Payload(marker)}, buffer)
        return buffer.getvalue()


BYTE_MUTATIONS = ("truncated", "empty", "wrong container", "pickle payload")


# --- CSV tables (another system's run, `tdcr sysid import`) ----------------------------------
@dataclass(frozen=True)
class CsvKind:
    """A CSV table with a header row: ``column`` (a number column whose middle row the number
    and dtype mutations change), ``required`` (a column to leave out); its ``shape`` mutation
    gives the middle row one field too many."""

    column: str
    required: str

    def mutate(self, valid: Path, mutation: str, marker: Path) -> bytes:
        raw = byte_mutation(valid.read_bytes(), mutation, binary=False)
        if raw is not None:
            return raw
        rows = [line.split(",") for line in valid.read_text().splitlines()]
        header, middle = rows[0], len(rows) // 2
        index = header.index(self.column)
        if mutation in NUMBERS:
            rows[middle][index] = str(NUMBERS[mutation])
        elif mutation == "wrong dtype":
            rows[middle][index] = "seven"
        elif mutation == "wrong shape":
            rows[middle].append("1.0")
        elif mutation == "missing key":
            drop = header.index(self.required)
            rows = [[cell for i, cell in enumerate(row) if i != drop] for row in rows]
        return ("\n".join(",".join(row) for row in rows) + "\n").encode()


CSV_MUTATIONS = ("truncated", "empty", "wrong container", "NaN", "+inf", "-inf", "wrong shape", "wrong dtype",
                 "missing key")  # fmt: skip
"""What a CSV table can carry (no JSON inside, no pickle; an extra column is ignored by design)."""


Mutator = NpzKind | JsonKind | TorchKind | ParquetKind | ByteKind | CsvKind
