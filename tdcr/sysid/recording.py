"""Recordings of plant runs: a Parquet file per run, written so a crash loses ≤ ~1 s.

One row per tracker reading, in the order they arrived; row ``t`` holds reading ``t`` and
the command sent in response to it (so the command of row ``t - 1`` produced the reading
of row ``t``: MATLAB's NARX convention, input delay 1 = previous row's command).

Columns (SI-ish units in the names; positions are null where the tracker was invalid):

====================  =====  ===============================================
column                type   meaning
====================  =====  ===============================================
time_s                f64    plant clock at the reading (s)
command_{a,b,c,d}_mm  f64    displacement command sent after the reading (mm)
displacement_*_mm     f64    encoder displacement of each tendon (mm)
tension_*_n           f64    load-cell tension of each tendon (N)
x_mm, y_mm, z_mm      f64    tracked tip position (mm), null when invalid
valid                 bool   the tracker returned a position
repaired              bool   the position was reconstructed offline
clipped               bool   the command was clipped to the tendon limit
====================  =====  ===============================================

Metadata (schema key ``tdcr``, JSON): format and version, tdcr version, run kind, seed,
excitation, plant config, whether the run completed, and the repair applied if any.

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
from tdcr.plant import Reading

FORMAT = "tdcr-recording"
FORMAT_VERSION = 1
TENDONS = "abcd"
SCHEMA = pa.schema(
    [("time_s", pa.float64())]
    + [(f"command_{t}_mm", pa.float64()) for t in TENDONS]
    + [(f"displacement_{t}_mm", pa.float64()) for t in TENDONS]
    + [(f"tension_{t}_n", pa.float64()) for t in TENDONS]
    + [(f"{axis}_mm", pa.float64()) for axis in "xyz"]
    + [("valid", pa.bool_()), ("repaired", pa.bool_()), ("clipped", pa.bool_())]
)


class RecordingError(TdcrError):
    """A recording file is missing, corrupt, of another schema or version."""


def journal_path(path: Path) -> Path:
    """Where rows of a run in progress (or crashed) are journaled."""
    return Path(f"{path}.partial")


@dataclass
class Recording:
    """A run as arrays (length T) plus its metadata."""

    time_s: np.ndarray
    commands_mm: np.ndarray
    """(T, 2): commands of tendons A and B (C = -B, D = -A)."""
    displacement_mm: np.ndarray
    tension_n: np.ndarray
    positions_mm: np.ndarray
    """(T, 3): tip positions; NaN exactly where ``valid`` and ``repaired`` are both False."""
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
    def known(self) -> np.ndarray:
        """Samples with a position: measured or repaired."""
        return self.valid | self.repaired

    def check_signals(self, source: Path | str = "the recording") -> None:
        """Refuse a recording whose time, command, displacement or tension column is not
        finite (NaN or inf), naming ``source`` (its file), the column and the first bad row:
        analyses of such a run would silently report nonsense (a lag of 0, NaN gains)."""
        signals = {
            "time_s": self.time_s[:, None],
            "command_{}_mm": self.commands_mm,
            "displacement_{}_mm": self.displacement_mm,
            "tension_{}_n": self.tension_n,
        }
        for pattern, values in signals.items():
            bad = ~np.isfinite(values)
            if bad.any():
                row, channel = (int(i[0]) for i in np.nonzero(bad))
                column = pattern.format(TENDONS[channel])
                raise RecordingError(
                    f"{source}: column {column} is not finite at row {row} "
                    f"({values[row, channel]!r}); fix or re-record the run"
                )

    def to_table(self) -> pa.Table:
        columns: dict[str, Any] = {"time_s": self.time_s}
        tendon_commands = np.column_stack([self.commands_mm, -self.commands_mm[:, ::-1]])
        for i, t in enumerate(TENDONS):
            columns[f"command_{t}_mm"] = tendon_commands[:, i]
            columns[f"displacement_{t}_mm"] = self.displacement_mm[:, i]
            columns[f"tension_{t}_n"] = self.tension_n[:, i]
        for i, axis in enumerate("xyz"):
            values = self.positions_mm[:, i]
            columns[f"{axis}_mm"] = pa.array(values, mask=~self.known, type=pa.float64())
        columns.update(valid=self.valid, repaired=self.repaired, clipped=self.clipped)
        table = pa.table({name: columns[name] for name in SCHEMA.names}, schema=SCHEMA)
        return table.replace_schema_metadata({"tdcr": json.dumps(self.metadata)})

    def write(self, path: Path, force: bool = False) -> None:
        """Write as Parquet atomically; refuse to overwrite unless ``force``."""
        path = Path(path)
        if path.exists() and not force:
            raise FileExistsError(f"{path} exists; pass --force to overwrite it")
        with atomic_path(path) as temporary:
            pq.write_table(self.to_table(), temporary)


def base_metadata(kind: str, **fields: Any) -> dict[str, Any]:
    """Metadata every recording carries; ``fields`` adds seed, excitation, plant config..."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "tdcr_version": __version__,
        "kind": kind,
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
        self.flush_every = flush_every
        self.count = 0 if earlier is None else len(earlier)
        self._rows: list[dict[str, Any]] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file, self._stream = self._start_journal(earlier)
        self.path.unlink(missing_ok=True)

    def _start_journal(self, earlier: Recording | None) -> tuple[Any, pa.ipc.RecordBatchStreamWriter]:
        """A new journal holding the schema, the metadata and ``earlier``'s rows, fsync'd and
        renamed into place: a crash now leaves the old journal or the new one, never neither."""
        schema = SCHEMA.with_metadata({"tdcr": json.dumps(self.metadata)})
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
        a, b = (float(v) for v in command_mm)
        row: dict[str, Any] = {"time_s": reading.time_s}
        for i, (t, command) in enumerate(zip(TENDONS, (a, b, -b, -a), strict=True)):
            row[f"command_{t}_mm"] = command
            row[f"displacement_{t}_mm"] = float(reading.tendon_displacement_mm[i])
            row[f"tension_{t}_n"] = float(reading.tendon_tension_n[i])
        for i, axis in enumerate("xyz"):
            row[f"{axis}_mm"] = None if reading.position_mm is None else float(reading.position_mm[i])
        row.update(valid=reading.valid, repaired=False, clipped=bool(clipped))
        self._rows.append(row)
        self.count += 1
        if len(self._rows) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write buffered rows to the journal and force them to disk."""
        if not self._rows:
            return
        self._stream.write_batch(pa.RecordBatch.from_pylist(self._rows, schema=SCHEMA))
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


def _from_table(table: pa.Table, source: Path) -> Recording:
    missing = [name for name in SCHEMA.names if name not in table.column_names]
    if missing:
        raise RecordingError(f"{source}: not a tdcr recording, missing column(s) {missing}")
    unknown = [name for name in table.column_names if name not in SCHEMA.names]
    if unknown:
        raise RecordingError(f"{source}: not a tdcr recording, unknown column(s) {unknown}")
    for name in SCHEMA.names:
        if table.schema.field(name).type != SCHEMA.field(name).type:
            raise RecordingError(
                f"{source}: column {name!r} has type {table.schema.field(name).type}, "
                f"expected {SCHEMA.field(name).type}"
            )
    raw = (table.schema.metadata or {}).get(b"tdcr")
    try:
        metadata = json.loads(raw) if raw else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise RecordingError(f"{source}: metadata is not valid JSON ({error})") from None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise RecordingError(f"{source}: metadata does not say format={FORMAT!r}; not a tdcr recording")
    if table.num_rows == 0 and metadata.get("complete"):  # a crashed run may end before its first row
        raise RecordingError(f"{source}: a finished recording of no samples; record the run again")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise RecordingError(
            f"{source}: recording format version {metadata.get('format_version')!r}, "
            f"this tdcr reads version {FORMAT_VERSION}; re-record or convert it"
        )

    def column(name: str) -> np.ndarray:
        return table.column(name).to_numpy(zero_copy_only=False)

    def floats(name: str) -> np.ndarray:
        return table.column(name).fill_null(np.nan).to_numpy(zero_copy_only=False).astype(float)

    positions = np.column_stack([floats(f"{axis}_mm") for axis in "xyz"])
    recording = Recording(
        time_s=column("time_s").astype(float),
        commands_mm=np.column_stack([column("command_a_mm"), column("command_b_mm")]).astype(float),
        displacement_mm=np.column_stack([column(f"displacement_{t}_mm") for t in TENDONS]).astype(float),
        tension_n=np.column_stack([column(f"tension_{t}_n") for t in TENDONS]).astype(float),
        positions_mm=positions,
        valid=column("valid").astype(bool),
        repaired=column("repaired").astype(bool),
        clipped=column("clipped").astype(bool),
        metadata=metadata,
    )
    has_position = np.all(np.isfinite(positions), axis=1)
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
