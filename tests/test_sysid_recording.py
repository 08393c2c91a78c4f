"""Recordings: round trip, crash safety (kill -9), resume, no overwriting, clear errors on bad files."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tdcr.cli import main
from tdcr.plant import Channel, Channels, MujocoTwin, Reading, SensorFaultError, endoscope_channels
from tdcr.sysid.collect import collect_run
from tdcr.sysid.excitation import ExcitationConfig, excitation_commands
from tdcr.sysid.recording import (
    Recording,
    RecordingError,
    RecordingWriter,
    base_metadata,
    journal_path,
    read_recording,
    recover,
    unfinished,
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
        from tdcr.plant import MujocoTwin, endoscope_channels
        from tdcr.sysid.recording import RecordingWriter, base_metadata
        twin = MujocoTwin()
        reading = twin.reset()
        metadata = base_metadata("identification", endoscope_channels())
        writer = RecordingWriter({str(path)!r}, metadata, flush_every=40)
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
    with (
        pytest.raises(KeyboardInterrupt),
        RecordingWriter(path, base_metadata("identification", endoscope_channels())) as writer,
    ):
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
    metadata = json.dumps(base_metadata("identification", endoscope_channels()))
    pq.write_table(
        pa.table({"time_s": [0.0], "x_mm": [1.0]}).replace_schema_metadata({"tdcr": metadata}), path
    )
    with pytest.raises(RecordingError, match=r"missing column\(s\) \['command_A_mm', 'command_B_mm'"):
        read_recording(path)


def test_a_version_1_recording_reads_as_the_endoscopes(tmp_path, small_run):
    """Files written before the widths were stored had fixed columns: lower-case tendons a-d,
    commands of all four tendons (C = -B, D = -A) and no channels in the metadata."""
    current = read_recording(small_run)
    table = pq.read_table(small_run)
    old_names = {f"command_{t}_mm": f"command_{t.lower()}_mm" for t in "AB"}
    for t in "ABCD":
        old_names[f"displacement_{t}_mm"] = f"displacement_{t.lower()}_mm"
        old_names[f"tension_{t}_n"] = f"tension_{t.lower()}_n"
    table = table.rename_columns([old_names.get(c, c) for c in table.column_names])
    table = table.append_column("command_c_mm", pa.array(-current.commands_mm[:, 1]))
    table = table.append_column("command_d_mm", pa.array(-current.commands_mm[:, 0]))
    meta = {k: v for k, v in current.metadata.items() if k != "channels"} | {"format_version": 1}
    pq.write_table(table.replace_schema_metadata({"tdcr": json.dumps(meta)}), tmp_path / "v1.parquet")
    old = read_recording(tmp_path / "v1.parquet")
    assert old.channels == endoscope_channels()
    for name in ("commands_mm", "displacement_mm", "tension_n", "positions_mm", "valid"):
        np.testing.assert_array_equal(getattr(old, name), getattr(current, name))


@pytest.mark.parametrize(("n_commands", "n_tendons", "n_outputs"), [(1, 0, 1), (4, 8, 6)])
def test_recordings_take_the_widths_and_names_of_their_channels(tmp_path, n_commands, n_tendons, n_outputs):
    channels = Channels(
        commands=tuple(Channel(f"m{i}", "V") for i in range(n_commands)),
        tendons=tuple(f"t{i}" for i in range(n_tendons)),
        outputs=tuple(Channel(f"q{i}", "rad" if i else "", "s") for i in range(n_outputs)),
    )
    rng = np.random.default_rng(0)
    count = 90
    valid = rng.random(count) > 0.1
    positions = rng.normal(size=(count, n_outputs))
    positions[~valid] = np.nan
    path = tmp_path / "other.parquet"
    with RecordingWriter(path, base_metadata("identification", channels), flush_every=7) as writer:
        for t in range(count):
            reading = Reading(
                t * 0.01,
                None if not valid[t] else positions[t],
                rng.normal(size=n_tendons),
                rng.normal(size=n_tendons),
                np.full(n_commands, float(t)),
            )
            writer.append(reading, np.full(n_commands, float(t)))
    recording = read_recording(path)
    assert recording.channels == channels
    assert recording.commands_mm.shape == (count, n_commands) and recording.tension_n.shape == (
        count,
        n_tendons,
    )
    np.testing.assert_array_equal(recording.positions_mm, positions)
    np.testing.assert_array_equal(recording.commands_mm[:, -1], np.arange(count))
    names = pq.read_table(path).column_names
    assert names[1] == "command_m0_V" and "q0" in names and (n_outputs < 2 or "q1_rad" in names)
    with RecordingWriter(tmp_path / "wrong.parquet", base_metadata("identification", channels)) as writer:
        wide = Reading(
            0.0, np.zeros(n_outputs + 1), np.zeros(n_tendons), np.zeros(n_tendons), np.zeros(n_commands)
        )
        with pytest.raises(SensorFaultError, match=f"position_mm has shape \\({n_outputs + 1},\\), expected"):
            writer.append(wide, np.zeros(n_commands))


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


KILL_COLLECT_AT_ROW_130 = """
import os, signal, sys
from tdcr.cli import main
from tdcr.sysid.recording import RecordingWriter

append = RecordingWriter.append

def append_then_die(self, *args):
    append(self, *args)
    if self.metadata["kind"] == "identification" and self.count == 130:
        os.kill(os.getpid(), signal.SIGKILL)

RecordingWriter.append = append_then_die
sys.exit(main(sys.argv[1:]))
"""


def test_collect_resume_after_kill_9_continues_the_excitation_and_marks_the_seam(tmp_path, capsys):
    out = tmp_path / "sysid"
    options = ["sysid", "collect", "--validation-samples", "100", "--step-samples", "80", "--out", str(out)]
    killed = subprocess.run(
        [sys.executable, "-c", KILL_COLLECT_AT_ROW_130, *options, "--samples", "300"], capture_output=True
    )
    assert killed.returncode == -9
    path = out / "identification.parquet"
    before = read_recording(path)
    assert len(before) == 120 and not before.complete  # three flushes of 40 rows survived

    assert main([*options, "--samples", "500", "--resume"]) == 2
    refused = capsys.readouterr().err
    assert "identification.parquet: cannot resume" in refused and "(run: 300, now: 500)" in refused
    assert len(read_recording(path)) == 120  # the refused resume left the journal alone

    assert main([*options, "--samples", "300", "--resume", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["identification"]["resumed_at"] == [120]
    assert payload["validation"]["resumed_at"] == [] and payload["validation"]["samples"] == 100
    after = read_recording(path)
    assert len(after) == 300 and after.complete and after.metadata["resumed_at"] == [120]
    assert not journal_path(path).exists()
    # The first 120 rows are the survivors, bit for bit; every row has its excitation sample.
    np.testing.assert_array_equal(after.positions_mm[:120], before.positions_mm)
    np.testing.assert_array_equal(after.tension_n[:120], before.tension_n)
    np.testing.assert_array_equal(
        after.commands_mm, excitation_commands(ExcitationConfig(seed=0), 300, n_commands=2)
    )
    # The resumed part starts from a tension reset of a fresh twin: row 120 is the reading
    # row 0 was (same reset, same seed), and the plant clock starts again at the seam.
    np.testing.assert_array_equal(after.positions_mm[120], after.positions_mm[0])
    assert after.time_s[120] == after.time_s[0]
    steps = np.diff(after.time_s)
    assert np.delete(steps, 119) == pytest.approx(0.025)

    assert main([*options, "--samples", "300", "--resume", "--json"]) == 0  # nothing left to do
    assert json.loads(capsys.readouterr().out)["identification"]["samples"] == 300
    assert read_recording(path).metadata == after.metadata


def test_resume_continues_an_incomplete_parquet_recording(tmp_path):
    path = tmp_path / "run.parquet"
    excitation = ExcitationConfig(seed=5)
    collect_run(MujocoTwin(), excitation, 100, path)
    full = read_recording(path)
    columns = [f.name for f in dataclasses.fields(Recording) if f.name != "metadata"]
    arrays = {name: getattr(full, name)[:60] for name in columns}
    head = Recording(**arrays, metadata={**full.metadata, "complete": False})
    head.write(path, force=True)  # as a run stopped by an exception leaves it
    assert unfinished(path) is not None
    collect_run(MujocoTwin(), excitation, 100, path, resume=True)
    resumed = read_recording(path)
    assert len(resumed) == 100 and resumed.complete and resumed.metadata["resumed_at"] == [60]
    np.testing.assert_array_equal(resumed.commands_mm, full.commands_mm)
    np.testing.assert_array_equal(resumed.positions_mm[:60], full.positions_mm[:60])
    assert unfinished(path) is None
