"""Recordings of plant runs: a Parquet file per run, written so a crash loses ≤ ~1 s.

One row per tracker reading, in the order they arrived; row ``t`` holds reading ``t`` and
the command sent in response to it (so the command of row ``t - 1`` produced the reading
of row ``t``: MATLAB's NARX convention, input delay 1 = previous row's command).

The widths come from the plant: the metadata's ``channels`` (:class:`~tdcr.plant.Channels`)
name the motors, the tendons and the tracked coordinates with their units, and the columns
follow from them (``positions`` are null where the tracker was invalid):

=========================  =====  ===============================================
column                     type   meaning
=========================  =====  ===============================================
time_s                     f64    plant clock at the reading (s)
command_{motor}_{unit}     f64    command sent to each motor after the reading
displacement_{tendon}_mm   f64    encoder displacement of each tendon (mm)
tension_{tendon}_n         f64    load-cell tension of each tendon (N)
{output}_{unit}            f64    each tracked coordinate, null when invalid
valid                      bool   the tracker returned a position
repaired                   bool   the position was reconstructed offline
clipped                    bool   the command was clipped to the tendon limit
=========================  =====  ===============================================

The endoscope's columns are ``command_A_mm, command_B_mm``, ``displacement_A_mm`` …
``tension_D_n`` and ``x_mm, y_mm, z_mm``; a system without tendons has no displacement or
tension columns; a channel without a unit has no unit suffix. Version-1 files (the
endoscope only, before the widths were stored) are read as the endoscope's.

Metadata (schema key ``tdcr``, JSON): format and version, tdcr version, run kind, seed,
excitation, plant config, the channels, whether the run completed, and the repair applied
if any.

While a run is recorded, rows go to an Arrow IPC stream journal ``<file>.partial``,
flushed and fsync'd every ``flush_every`` rows; :meth:`RecordingWriter.close` turns it into
the Parquet file atomically. After a crash :func:`read_recording` still reads the journal
(marked incomplete) and :func:`recover` closes it into a Parquet file; or
:func:`unfinished` hands its rows to a new :class:`RecordingWriter` that continues the run
(``tdcr sysid collect --resume``; the metadata's ``resumed_at`` lists the row indices where
a resumed part starts).

Long module: one file format (its schema, crash-safe writer, readers and recovery) kept
whole, so that writing and reading it have one definition to agree on.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tdcr import __version__
from tdcr.errors import TdcrError
from tdcr.io import atomic_path
from tdcr.plant import Channels, Reading, endoscope_channels
from tdcr.plant.interface import check_reading

FORMAT = "tdcr-recording"
FORMAT_VERSION = 2
FLAGS = ("valid", "repaired", "clipped")


class RecordingError(TdcrError):
    """A recording file is missing, corrupt, of another schema or version."""


def _with_unit(name: str, unit: str) -> str:
    return f"{name}_{unit}" if unit else name


@dataclass(frozen=True)
class Columns:
    """The column names of a recording of ``channels``, grouped as the arrays they fill."""

    commands: tuple[str, ...]
    displacements: tuple[str, ...]
    tensions: tuple[str, ...]
    outputs: tuple[str, ...]

    @classmethod
    def of(cls, channels: Channels) -> Columns:
        return cls(
            commands=tuple(_with_unit(f"command_{c.name}", c.unit) for c in channels.commands),
            displacements=tuple(f"displacement_{t}_mm" for t in channels.tendons),
            tensions=tuple(f"tension_{t}_n" for t in channels.tendons),
            outputs=tuple(_with_unit(c.name, c.unit) for c in channels.outputs),
        )

    def schema(self) -> pa.Schema:
        """The Arrow schema; RecordingError if two channels give the same column."""
        names = ["time_s", *self.commands, *self.displacements, *self.tensions, *self.outputs, *FLAGS]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise RecordingError(f"channels give the column(s) {repeated} twice; rename the channels")
        types = {flag: pa.bool_() for flag in FLAGS}
        return pa.schema([(name, types.get(name, pa.float64())) for name in names])


def recording_channels(metadata: dict[str, Any], source: Path | str) -> Channels:
    """The channels a recording's metadata names, or a RecordingError saying what is wrong."""
    if "channels" not in metadata:
        raise RecordingError(f"{source}: metadata has no 'channels' (what its columns are); re-record it")
    try:
        return Channels.from_dict(metadata["channels"])
    except ValueError as error:
        raise RecordingError(f"{source}: metadata's channels are malformed: {error}") from None


def journal_path(path: Path) -> Path:
    """Where rows of a run in progress (or crashed) are journaled."""
    return Path(f"{path}.partial")


@dataclass
class Recording:
    """A run as arrays (length T) plus its metadata."""

    time_s: np.ndarray
    commands_mm: np.ndarray
    """(T, n_commands): the command of each motor (in its channel's unit)."""
    displacement_mm: np.ndarray
    """(T, n_tendons): encoder displacements (mm)."""
    tension_n: np.ndarray
    """(T, n_tendons): load-cell tensions (N)."""
    positions_mm: np.ndarray
    """(T, n_outputs): tracked coordinates; NaN exactly where ``valid`` and ``repaired`` are
    both False."""
    valid: np.ndarray
    repaired: np.ndarray
    clipped: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def complete(self) -> bool:
        return bool(self.metadata.get("complete", False))

    @property
    def channels(self) -> Channels:
        """What the columns are (the metadata's ``channels``)."""
        return recording_channels(self.metadata, "the recording")

    @property
    def known(self) -> np.ndarray:
        """Samples with a position: measured or repaired."""
        return self.valid | self.repaired

    def check_signals(self, source: Path | str = "the recording") -> None:
        """Refuse a recording whose time, command, displacement or tension column is not
        finite (NaN or inf), naming ``source`` (its file), the column and the first bad row:
        analyses of such a run would silently report nonsense (a lag of 0, NaN gains)."""
        columns = Columns.of(self.channels)
        signals = {
            ("time_s",): self.time_s[:, None],
            columns.commands: self.commands_mm,
            columns.displacements: self.displacement_mm,
            columns.tensions: self.tension_n,
        }
        for names, values in signals.items():
            bad = ~np.isfinite(values)
            if bad.any():
                row, channel = (int(i[0]) for i in np.nonzero(bad))
                raise RecordingError(
                    f"{source}: column {names[channel]} is not finite at row {row} "
                    f"({values[row, channel]!r}); fix or re-record the run"
                )

    def check_widths(self, source: Path | str = "the recording") -> None:
        """Refuse arrays whose widths differ from the channels' (a RecordingError naming them)."""
        channels = self.channels
        widths = {
            "commands_mm": channels.n_commands,
            "displacement_mm": channels.n_tendons,
            "tension_n": channels.n_tendons,
            "positions_mm": channels.n_outputs,
        }
        for name, width in widths.items():
            shape = np.shape(getattr(self, name))
            if shape != (len(self), width):
                raise RecordingError(
                    f"{source}: {name} has shape {shape}; its channels need ({len(self)}, {width})"
                )

    def to_table(self) -> pa.Table:
        self.check_widths()
        columns = Columns.of(self.channels)
        data: dict[str, Any] = {"time_s": self.time_s}
        for names, values in (
            (columns.commands, self.commands_mm),
            (columns.displacements, self.displacement_mm),
            (columns.tensions, self.tension_n),
        ):
            data.update({name: values[:, i] for i, name in enumerate(names)})
        for i, name in enumerate(columns.outputs):
            data[name] = pa.array(self.positions_mm[:, i], mask=~self.known, type=pa.float64())
        data.update(valid=self.valid, repaired=self.repaired, clipped=self.clipped)
        table = pa.table(data, schema=columns.schema())
        return table.replace_schema_metadata({"tdcr": json.dumps(self.metadata)})

    def write(self, path: Path, force: bool = False) -> None:
        """Write as Parquet atomically; refuse to overwrite unless ``force``."""
        path = Path(path)
        if path.exists() and not force:
            raise FileExistsError(f"{path} exists; pass --force to overwrite it")
        with atomic_path(path) as temporary:
            pq.write_table(self.to_table(), temporary)


def base_metadata(kind: str, channels: Channels, **fields: Any) -> dict[str, Any]:
    """Metadata every recording carries: its kind and ``channels`` (what its columns are);
    ``fields`` adds seed, excitation, plant config..."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "tdcr_version": __version__,
        "kind": kind,
        "channels": channels.to_dict(),
        "complete": False,
        **fields,
    }


class RecordingWriter:
    """Append readings as they arrive; crash-safe (journal) and atomic on close.

    Use as a context manager. An exception inside the block still closes the file, marked
    incomplete; a hard kill leaves the journal, which :func:`read_recording` can read.
    """

    def __init__(
        self,
        path: Path,
        metadata: dict[str, Any],
        force: bool = False,
        flush_every: int = 40,
        earlier: Recording | None = None,
    ) -> None:
        """``earlier``: the rows of an unfinished run this one continues (see :func:`unfinished`);
        they start the new journal, which atomically replaces the old one and any incomplete
        Parquet file at ``path``."""
        self.path = Path(path)
        self.journal = journal_path(self.path)
        if not force and earlier is None:
            for existing in (self.path, self.journal):
                if existing.exists():
                    raise FileExistsError(
                        f"{existing} exists; pass --force to overwrite it"
                        + (" (or `tdcr sysid recover` it)" if existing == self.journal else "")
                    )
        self.metadata = dict(metadata)
        self.channels = recording_channels(self.metadata, self.path)
        self._columns = Columns.of(self.channels)
        self._schema = self._columns.schema()
        self.flush_every = flush_every
        self.count = 0 if earlier is None else len(earlier)
        self._rows: list[dict[str, Any]] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file, self._stream = self._start_journal(earlier)
        self.path.unlink(missing_ok=True)

    def _start_journal(self, earlier: Recording | None) -> tuple[Any, pa.ipc.RecordBatchStreamWriter]:
        """A new journal holding the schema, the metadata and ``earlier``'s rows, fsync'd and
        renamed into place: a crash now leaves the old journal or the new one, never neither."""
        schema = self._schema.with_metadata({"tdcr": json.dumps(self.metadata)})
        temporary = self.journal.with_name(f".{self.journal.name}.tmp")
        stream_file = open(temporary, "wb")  # noqa: SIM115  (closed in close())
        stream = pa.ipc.new_stream(stream_file, schema)
        if earlier is not None and len(earlier):
            stream.write_table(earlier.to_table().replace_schema_metadata(schema.metadata))
        stream_file.flush()
        os.fsync(stream_file.fileno())
        os.replace(temporary, self.journal)
        return stream_file, stream

    def append(self, reading: Reading, command_mm: np.ndarray, clipped: bool = False) -> None:
        """Record one reading and the command sent in response to it (and if it was clipped)."""
        check_reading(reading, self.channels)
        columns = self._columns
        row: dict[str, Any] = {"time_s": reading.time_s}
        for names, values in (
            (columns.commands, np.asarray(command_mm, dtype=float).reshape(self.channels.n_commands)),
            (columns.displacements, reading.tendon_displacement_mm),
            (columns.tensions, reading.tendon_tension_n),
        ):
            row.update({name: float(v) for name, v in zip(names, values, strict=True)})
        for i, name in enumerate(columns.outputs):
            row[name] = None if reading.position_mm is None else float(reading.position_mm[i])
        row.update(valid=reading.valid, repaired=False, clipped=bool(clipped))
        self._rows.append(row)
        self.count += 1
        if len(self._rows) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write buffered rows to the journal and force them to disk."""
        if not self._rows:
            return
        self._stream.write_batch(pa.RecordBatch.from_pylist(self._rows, schema=self._schema))
        self._rows = []
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self, complete: bool = True) -> Path:
        """Finish the journal and write the Parquet file (``complete`` goes in the metadata)."""
        self.flush()
        self._stream.close()
        self._file.close()
        recording = _read_journal(self.journal)
        recording.metadata.update(complete=complete, n_samples=len(recording))
        recording.write(self.path, force=True)
        self.journal.unlink()
        return self.path

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.close(complete=kind is None)


def _metadata(table: pa.Table, source: Path) -> dict[str, Any]:
    raw = (table.schema.metadata or {}).get(b"tdcr")
    try:
        metadata = json.loads(raw) if raw else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise RecordingError(f"{source}: metadata is not valid JSON ({error})") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise RecordingError(f"{source}: metadata does not say format={FORMAT!r}; not a tdcr recording")
    if table.num_rows == 0 and metadata.get("complete"):  # a crashed run may end before its first row
        raise RecordingError(f"{source}: a finished recording of no samples; record the run again")
    return metadata


def _upgraded_v1(table: pa.Table, metadata: dict[str, Any]) -> tuple[pa.Table, dict[str, Any]]:
    """A version-1 recording (the endoscope's fixed columns: commands of tendons a-d with
    C = -B, D = -A, lower-case tendon names) as version 2: its motors A and B, its tendons."""
    names = {f"command_{t}_mm": f"command_{t.upper()}_mm" for t in "ab"}
    for t in "abcd":
        names.update(
            {
                f"displacement_{t}_mm": f"displacement_{t.upper()}_mm",
                f"tension_{t}_n": f"tension_{t.upper()}_n",
            }
        )
    dropped = [c for c in ("command_c_mm", "command_d_mm") if c in table.column_names]
    table = table.drop_columns(dropped)
    table = table.rename_columns([names.get(c, c) for c in table.column_names])
    return table, {**metadata, "format_version": FORMAT_VERSION, "channels": endoscope_channels().to_dict()}


def _from_table(table: pa.Table, source: Path) -> Recording:
    metadata = _metadata(table, source)
    if metadata.get("format_version") == 1:
        table, metadata = _upgraded_v1(table, metadata)
    if metadata.get("format_version") != FORMAT_VERSION:
        raise RecordingError(
            f"{source}: recording format version {metadata.get('format_version')!r}, "
            f"this tdcr reads versions 1 and {FORMAT_VERSION}; re-record or convert it"
        )
    columns = Columns.of(recording_channels(metadata, source))
    schema = columns.schema()
    missing = [name for name in schema.names if name not in table.column_names]
    if missing:
        raise RecordingError(f"{source}: not a tdcr recording of its channels, missing column(s) {missing}")
    unknown = [name for name in table.column_names if name not in schema.names]
    if unknown:
        raise RecordingError(f"{source}: not a tdcr recording of its channels, unknown column(s) {unknown}")
    for name in schema.names:
        if table.schema.field(name).type != schema.field(name).type:
            raise RecordingError(
                f"{source}: column {name!r} has type {table.schema.field(name).type}, "
                f"expected {schema.field(name).type}"
            )

    def column(name: str) -> np.ndarray:
        return table.column(name).to_numpy(zero_copy_only=False)

    def floats(names: tuple[str, ...]) -> np.ndarray:
        values = [table.column(n).fill_null(np.nan).to_numpy(zero_copy_only=False) for n in names]
        return np.column_stack(values).astype(float) if values else np.zeros((table.num_rows, 0))

    recording = Recording(
        time_s=column("time_s").astype(float),
        commands_mm=floats(columns.commands),
        displacement_mm=floats(columns.displacements),
        tension_n=floats(columns.tensions),
        positions_mm=floats(columns.outputs),
        valid=column("valid").astype(bool),
        repaired=column("repaired").astype(bool),
        clipped=column("clipped").astype(bool),
        metadata=metadata,
    )
    has_position = np.all(np.isfinite(recording.positions_mm), axis=1)
    if np.any(has_position != recording.known):
        raise RecordingError(f"{source}: positions disagree with the valid/repaired flags (corrupt file)")
    recording.check_signals(source)
    return recording


def _read_journal(journal: Path) -> Recording:
    """Read every complete batch of a journal; a torn last batch (a crash) is dropped."""
    batches = []
    try:
        with pa.ipc.open_stream(pa.OSFile(str(journal))) as reader:
            schema = reader.schema
            while True:
                try:
                    batches.append(reader.read_next_batch())
                except StopIteration:
                    break
                except (pa.ArrowInvalid, OSError):
                    break
    except (pa.ArrowInvalid, OSError) as error:
        raise RecordingError(f"{journal}: journal unreadable ({error})") from error
    table = pa.Table.from_batches(batches, schema=schema) if batches else schema.empty_table()
    return _from_table(table, journal)


def read_recording(path: Path) -> Recording:
    """Read a recording; falls back to the journal of a crashed run (``complete`` False)."""
    path = Path(path)
    if not path.exists():
        journal = journal_path(path)
        if journal.exists():
            recording = _read_journal(journal)
            recording.metadata["complete"] = False
            return recording
        raise FileNotFoundError(f"{path}: no such recording (run `tdcr sysid collect` first)")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as error:
        raise RecordingError(
            f"{path}: not a readable Parquet recording ({error}); if its run crashed, "
            f"`tdcr sysid recover {path}` rebuilds it from the journal"
        ) from error
    return _from_table(table, path)


def unfinished(path: Path) -> Recording | None:
    """The rows so far of the run recorded at ``path`` if it did not finish, else None.

    The journal of a killed run wins (it holds every row an incomplete Parquet file written
    from it could hold); then an incomplete Parquet file (a run stopped by an exception, or
    recovered). None when ``path`` is a complete recording or nothing was recorded.
    """
    path = Path(path)
    if journal_path(path).exists():
        return _read_journal(journal_path(path))
    if path.exists():
        recording = read_recording(path)
        return None if recording.complete else recording
    return None


def recover(path: Path) -> Recording:
    """Close a crashed run's journal into ``path`` (marked incomplete); returns it."""
    path = Path(path)
    journal = journal_path(path)
    if not journal.exists():
        raise FileNotFoundError(f"{journal}: no journal to recover")
    recording = _read_journal(journal)
    recording.metadata.update(complete=False, n_samples=len(recording))
    recording.write(path, force=True)
    journal.unlink()
    return recording
