"""Recordings of other systems: a table of their signals (CSV) as a tdcr recording.

``tdcr sysid import`` turns a CSV file with one row per sample into the Parquet recording
the rest of ``tdcr sysid`` reads: the named command and output columns (each with its unit),
the sample times from a time column or a rate, and an output that is empty or NaN in a row
marking that sample invalid (a tracker dropout, repaired by ``tdcr sysid repair``). A system
without tendons has no displacement or tension columns.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from tdcr.plant import Channel, Channels
from tdcr.sysid.recording import Recording, RecordingError, base_metadata


@dataclass(frozen=True)
class ColumnSpec:
    """A CSV column to import: its name and its signal's unit (``NAME`` or ``NAME:UNIT``)."""

    name: str
    unit: str = ""

    @classmethod
    def parse(cls, text: str) -> ColumnSpec:
        name, _, unit = text.partition(":")
        if not name.isidentifier() or (unit and not unit.isidentifier()):
            raise RecordingError(
                f"column {text!r}: give NAME or NAME:UNIT, each letters, digits and _ (e.g. voltage:V)"
            )
        return cls(name, unit)


def _read_table(path: Path) -> pa.Table:
    try:
        return pacsv.read_csv(path)
    except (pa.ArrowInvalid, OSError, UnicodeDecodeError) as error:
        detail = str(error).splitlines()[0]
        raise RecordingError(f"{path}: not a CSV table with a header row ({detail})") from None


def _floats(table: pa.Table, name: str, path: Path) -> np.ndarray:
    if name not in table.column_names:
        raise RecordingError(f"{path}: no column {name!r} (it has {table.column_names}); name the right one")
    column = table.column(name)
    if not (
        pa.types.is_integer(column.type) or pa.types.is_floating(column.type) or pa.types.is_null(column.type)
    ):
        raise RecordingError(f"{path}: column {name!r} holds {column.type}, not numbers")
    return column.fill_null(np.nan).to_numpy(zero_copy_only=False).astype(float)


def _sample_times(table: pa.Table, path: Path, time_column: str | None, rate_hz: float | None) -> np.ndarray:
    if (time_column is None) == (rate_hz is None):
        raise RecordingError("give the sample times by exactly one of --time COLUMN and --rate HZ")
    if time_column is None:
        return np.arange(table.num_rows) / rate_hz
    time_s = _floats(table, time_column, path)
    steps = np.diff(time_s)
    if not np.all(np.isfinite(time_s)) or np.any(steps <= 0):
        raise RecordingError(f"{path}: column {time_column!r} must be finite, strictly increasing times (s)")
    return time_s


def import_table(
    path: Path,
    commands: list[ColumnSpec],
    outputs: list[ColumnSpec],
    kind: str,
    time_column: str | None = None,
    rate_hz: float | None = None,
) -> Recording:
    """The recording of the CSV table at ``path``: ``commands`` and ``outputs`` named columns
    (NaN or empty outputs make a sample invalid; commands must be finite), times from
    ``time_column`` (s) or ``rate_hz``. Any problem is a :class:`RecordingError` naming the
    file and what to fix."""
    path = Path(path)
    table = _read_table(path)
    if table.num_rows < 2:
        raise RecordingError(f"{path}: holds {table.num_rows} row(s); a run needs at least 2")
    time_s = _sample_times(table, path, time_column, rate_hz)
    command_values = np.column_stack([_floats(table, c.name, path) for c in commands])
    output_values = np.column_stack([_floats(table, c.name, path) for c in outputs])
    if not np.all(np.isfinite(command_values)):
        row = int(np.nonzero(~np.all(np.isfinite(command_values), axis=1))[0][0])
        raise RecordingError(
            f"{path}: a command is empty or not finite in data row {row}; commands must be known"
        )
    valid = np.all(np.isfinite(output_values), axis=1)
    output_values[~valid] = np.nan
    channels = Channels(
        commands=tuple(Channel(c.name, c.unit) for c in commands),
        tendons=(),
        outputs=tuple(Channel(c.name, c.unit, "sensor") for c in outputs),
    )
    count = table.num_rows
    rate = rate_hz if rate_hz is not None else float(1.0 / np.median(np.diff(time_s)))
    metadata = base_metadata(kind, channels, complete=True, rate_hz=rate, source=path.name, n_samples=count)
    return Recording(
        time_s=time_s,
        commands_mm=command_values,
        displacement_mm=np.zeros((count, 0)),
        tension_n=np.zeros((count, 0)),
        positions_mm=output_values,
        valid=valid,
        repaired=np.zeros(count, dtype=bool),
        clipped=np.zeros(count, dtype=bool),
        metadata=metadata,
    )
