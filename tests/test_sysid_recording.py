"""Recordings: round trip, crash safety (kill -9), refusal to overwrite, clear errors on bad files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tdcr.plant import MujocoTwin
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig
from tdcr.sysid.recording import (
    RecordingError,
    RecordingWriter,
    base_metadata,
    journal_path,
    read_recording,
    recover,
)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "identification.parquet"
    collect_run(MujocoTwin(), ExcitationConfig(seed=3), 400, path)
    return path


def test_collected_run_round_trips_with_metadata(small_run):
    recording = read_recording(small_run)
    assert len(recording) == 400
    assert recording.complete
    meta = recording.metadata
    assert meta["kind"] == "identification" and meta["seed"] == 3 and meta["excitation"]["kind"] == "square"
    assert meta["plant"]["config"]["seed"] == 0 and meta["tdcr_version"]
    # Row t holds the command sent after reading t; the excitation holds each level 10 samples.
    assert np.all(np.abs(recording.commands_mm) <= 8.0)
    assert np.all(recording.commands_mm[:10] == recording.commands_mm[0])
    assert not np.any(np.isnan(recording.positions_mm[recording.valid]))
    assert np.all(np.isnan(recording.positions_mm[~recording.valid]))
    assert np.all(np.diff(recording.time_s) == pytest.approx(0.025))


def test_invalid_positions_are_nulls_in_the_file(small_run):
    table = pq.read_table(small_run)
    invalid = int((~table.column("valid").to_numpy()).sum())
    assert invalid > 0
    assert table.column("x_mm").null_count == invalid


def test_recording_is_never_overwritten_without_force(small_run):
    with pytest.raises(FileExistsError, match="--force"):
        collect_run(MujocoTwin(), ExcitationConfig(), 10, small_run)


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "crash.parquet"
    script = textwrap.dedent(f"""
        import os, signal
        import numpy as np
        from tdcr.plant import MujocoTwin
        from tdcr.sysid.recording import RecordingWriter, base_metadata
        twin = MujocoTwin()
        reading = twin.reset()
        writer = RecordingWriter({str(path)!r}, base_metadata("identification"), flush_every=40)
        for k in range(130):
            sent = twin.step((4.0, -4.0))
            writer.append(reading, sent.command_mm, sent.clipped)
            reading = sent
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert result.returncode == -9
    assert not path.exists() and journal_path(path).exists()
    survivor = read_recording(path)
    assert len(survivor) == 120  # three full flushes of 40 rows; 10 rows (0.25 s) lost
    assert not survivor.complete
    recovered = recover(path)
    assert len(recovered) == 120
    again = read_recording(path)
    assert not again.complete and again.metadata["n_samples"] == 120
    assert not journal_path(path).exists()


def test_exception_inside_a_run_closes_the_file_as_incomplete(tmp_path):
    path = tmp_path / "aborted.parquet"
    twin = MujocoTwin()
    reading = twin.reset()
    with pytest.raises(KeyboardInterrupt), RecordingWriter(path, base_metadata("identification")) as writer:
        for _ in range(50):
            writer.append(reading, np.zeros(2))
        raise KeyboardInterrupt
    recording = read_recording(path)
    assert len(recording) == 50 and not recording.complete


def test_corrupted_file_gets_a_clear_error(tmp_path):
    path = tmp_path / "broken.parquet"
    path.write_bytes(os.urandom(2000))
    with pytest.raises(RecordingError, match=r"broken\.parquet: not a readable Parquet recording.*recover"):
        read_recording(path)


def test_truncated_file_gets_a_clear_error(tmp_path, small_run):
    path = tmp_path / "truncated.parquet"
    path.write_bytes(small_run.read_bytes()[:-500])
    with pytest.raises(RecordingError, match=r"truncated\.parquet"):
        read_recording(path)


def test_wrong_schema_names_the_missing_columns(tmp_path):
    path = tmp_path / "other.parquet"
    pq.write_table(pa.table({"time_s": [0.0], "x_mm": [1.0]}), path)
    with pytest.raises(RecordingError, match=r"missing column\(s\) \['command_a_mm'"):
        read_recording(path)


def test_other_format_version_is_refused(tmp_path, small_run):
    table = pq.read_table(small_run)
    meta = json.loads(table.schema.metadata[b"tdcr"])
    meta["format_version"] = 99
    path = tmp_path / "future.parquet"
    pq.write_table(table.replace_schema_metadata({"tdcr": json.dumps(meta)}), path)
    with pytest.raises(RecordingError, match="version 99"):
        read_recording(path)


def test_missing_recording_says_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError, match="tdcr sysid collect"):
        read_recording(tmp_path / "nothing.parquet")
