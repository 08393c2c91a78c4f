"""The bench tests' shared parts, for ROS 1 (tests/test_bench_ros.py) and ROS 2
(tests/test_bench_ros2.py): a graph's environment and bench config fields, the twin served as
the bench node in a process of its own, tdcr's commands run against it, and the checks that
hold whichever ROS carries the messages (each ``check_*`` is one test's body).

Every process started here is stopped by the caller's fixture or by :func:`finish`, also on
failure. Nothing waits for a wall-clock budget: the waits are for events (a file, an exit)
with timeouts that only catch hangs.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tdcr.plant import MujocoTwin, TwinConfig
from tdcr.sysid.recording import Recording, RecordingError, journal_path, read_recording

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 300.0
"""Timeout that only catches a hang (a run here takes seconds)."""
TWIN = {"reset_tension_s": 0.5, "reset_settle_s": 0.25}
"""The served twin: a short tension reset, so that resets cost little real time."""


@dataclass
class Graph:
    """A ROS graph to run on: the environment of its processes, the bench config fields that
    reach it and the ``serve-twin`` options that serve the twin on it."""

    env: dict[str, str]
    fields: dict[str, Any]
    serve_args: tuple[str, ...] = ()
    children: dict[str, int] = field(default_factory=dict)
    """Pids of processes the graph's own fixture must stop (ROS 1: the master, rosout)."""


def process_env(tmp_path: Path, **ros: str) -> dict[str, str]:
    """This process's environment with tdcr importable, ROS's files under ``tmp_path`` and ``ros``."""
    pythonpath = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": pythonpath, "ROS_HOME": str(tmp_path / "ros_home"), **ros}


def wait_for(condition, what: str, timeout_s: float = HANG_S, poll_s: float = 0.05):
    """Poll ``condition`` until it returns something other than None or False; fail naming
    ``what`` on a hang."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value is not None and value is not False:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def stop_group(process: subprocess.Popen) -> None:
    """Stop a process started in its own session, and its children (SIGCONT first: it may be stopped)."""
    if process.poll() is None:
        for number in (signal.SIGCONT, signal.SIGTERM):
            os.killpg(process.pid, number)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(30)


@dataclass
class Node:
    """The served twin: its process and its log of published readings."""

    process: subprocess.Popen
    log: Path

    def readings(self) -> np.ndarray:
        """The node's log so far (structured array: stamp_s, event, command_*_mm, x/y/z_mm)."""
        lines = self.log.read_text().splitlines(keepends=True)
        complete = "".join(line for line in lines if line.endswith("\n"))
        return np.genfromtxt(io.StringIO(complete), delimiter=",", names=True, dtype=None, encoding=None)


@contextlib.contextmanager
def served_twin(tmp_path: Path, graph: Graph, name: str = "node") -> Iterator[Node]:
    """``tdcr bench serve-twin`` on the graph, once it publishes; stopped at the block's end."""
    config = tmp_path / "twin.json"
    config.write_text(json.dumps(TWIN))
    log = tmp_path / f"{name}.csv"
    args = ["bench", "serve-twin", *graph.serve_args, "--config", str(config), "--log", str(log)]
    with (tmp_path / f"{name}.err").open("w") as err:
        node = Node(tdcr(args, graph.env, stderr=err), log)
    try:
        wait_for(
            lambda: node.process.poll() is not None or (log.exists() and len(log.read_text()) > 200),
            "the twin node to publish",
        )
        assert node.process.poll() is None, (tmp_path / f"{name}.err").read_text()
        yield node
    finally:
        stop_group(node.process)


def bench_config(tmp_path: Path, graph: Graph, **fields) -> Path:
    path = tmp_path / "bench.json"
    values = {"kind": "bench", **graph.fields, "connect_timeout_s": HANG_S, "watchdog_s": 5.0}
    path.write_text(json.dumps({**values, **fields}))
    return path


def tdcr(args: list[str], env: dict[str, str], **popen) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tdcr.cli", *args], env=env, start_new_session=True, text=True, **popen
    )


def collect_args(config: Path, out: Path, samples: int) -> list[str]:
    return [
        *("sysid", "collect", "--config", str(config), "--out", str(out), "--samples", str(samples)),
        *("--validation-samples", "40", "--step-samples", "80", "--json"),
    ]


def positions(log: np.ndarray) -> np.ndarray:
    return np.stack([log["x_mm"], log["y_mm"], log["z_mm"]], axis=1)


def applied(log: np.ndarray) -> np.ndarray:
    return np.stack([log["command_a_mm"], log["command_b_mm"]], axis=1)


def ticks_of(recording: Recording, log: np.ndarray) -> np.ndarray:
    """The node log's line for each recorded row: row 0 by its (noisy, so unique) position,
    the others by their time since row 0, which is the difference of the ROS stamps."""
    matches = np.flatnonzero(np.all(np.abs(positions(log) - recording.positions_mm[0]) < 1e-9, axis=1))
    assert len(matches) == 1, "the first recorded reading must be one published reading"
    stamps = log["stamp_s"] - log["stamp_s"][matches[0]]
    ticks = np.searchsorted(stamps, recording.time_s - recording.time_s[0] - 1e-4)
    np.testing.assert_allclose(stamps[ticks], recording.time_s - recording.time_s[0], atol=1e-5)
    return ticks


def replay_on_the_twin(log: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The node's history (its resets and the commands in force) replayed on a direct twin:
    the readings it gives (NaN when invalid) and the true tip positions."""
    twin = MujocoTwin(TwinConfig.from_dict(TWIN))
    measured, true = [], []
    for event, command in zip(log["event"], applied(log), strict=True):
        reading = twin.reset() if event == "reset" else twin.step(command)
        measured.append(np.full(3, np.nan) if reading.position_mm is None else reading.position_mm)
        true.append(twin.tip_position_mm())
    return np.array(measured), np.array(true)


def first_tick(commands: np.ndarray, command: np.ndarray) -> int:
    """Index of the first of ``commands`` equal to ``command``."""
    return int(np.flatnonzero(np.all(commands == command, axis=1))[0])


def finish(process: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=HANG_S)
    finally:
        stop_group(process)
    return process.returncode, out, err


def run_tdcr(args: list[str], graph: Graph) -> tuple[int, str, str]:
    """A tdcr command on the graph, to its end: (exit status, stdout, stderr)."""
    return finish(tdcr(args, graph.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))


def stopped(node: Node) -> np.ndarray | None:
    """The node's log once the command in force is zero."""
    log = node.readings()
    return log if np.all(applied(log)[-1] == 0) else None


def running_on(node: Node, lines: int) -> np.ndarray | None:
    """The node's log once it has more than ``lines`` lines."""
    log = node.readings()
    return log if log.size > lines else None


def check_collect_matches_the_twin(tmp_path: Path, graph: Graph, node: Node) -> None:
    """``sysid collect`` over the graph records what the node published, reading for reading,
    with one step of delay; the node's history replayed on a direct twin gives its readings."""
    code, out, err = run_tdcr(collect_args(bench_config(tmp_path, graph), tmp_path / "sysid", 240), graph)
    assert code == 0, err
    assert json.loads(out)["identification"]["samples"] == 240
    wait_for(lambda: stopped(node), "the zero command at exit")  # the step run ends at 4 mm
    stop_group(node.process)
    log = node.readings()
    measured, true = replay_on_the_twin(log)
    # the node is the twin: the same history (resets, commands) gives the same readings, bit for bit
    assert np.array_equal(np.isnan(measured), np.isnan(positions(log)))
    np.testing.assert_array_equal(measured[~np.isnan(measured)], positions(log)[~np.isnan(measured)])
    for run in ("identification", "validation", "step"):
        recording = read_recording(tmp_path / "sysid" / f"{run}.parquet")
        assert recording.complete and recording.metadata["plant"]["class"] == "BenchPlant"
        ticks = ticks_of(recording, log)
        assert np.all(np.diff(ticks) >= 1)
        # the bridge loses nothing: every recorded reading is the published one (validity too) ...
        valid = recording.valid
        assert np.array_equal(valid, ~np.isnan(log["x_mm"][ticks]))
        np.testing.assert_allclose(recording.positions_mm[valid], positions(log)[ticks][valid], atol=1e-9)
        # ... within the tracker's noise (σ = 0.1 mm) of the twin's true tip position
        assert np.abs(recording.positions_mm[valid] - true[ticks][valid]).max() < 6 * 0.1
        # one step of delay: the command answering reading k is in force from the next period on
        sent = recording.commands_mm[:-1]
        lags = np.array(
            [first_tick(applied(log)[t + 1 :], c) + 1 for t, c in zip(ticks[:-1], sent, strict=True)]
        )
        assert lags.min() >= 1
        assert np.mean(lags == 1) > 0.5, (
            "most commands must make their period (misses are counted, not asserted)"
        )


TRAINING_STEPS, EVALUATIONS = 150, 2
"""The short training run: 150 steps, two evaluations (episodes of 200 steps)."""


def check_training_runs_every_step_on_the_bench(tmp_path: Path, graph: Graph, node: Node) -> None:
    """``tdcr train --backend plant`` on the bench: every command the agent sent was in force."""
    args = [
        *("train", "--backend", "plant", "--config", str(bench_config(tmp_path, graph)), "--task", "local"),
        *("--steps", str(TRAINING_STEPS), "--evaluations", str(EVALUATIONS), "--checkpoint-every", "0"),
        *("--out", str(tmp_path / "train"), "--json"),
    ]
    code, out, err = run_tdcr(args, graph)
    assert code == 0, err
    result = json.loads(out)
    assert result["steps"] == TRAINING_STEPS and np.isfinite(result["final_score_mm"])
    assert json.loads((tmp_path / "train" / "run.json").read_text())["spec"]["twin_config"]["kind"] == "bench"
    stop_group(node.process)
    log = node.readings()
    commands = applied(log)
    assert np.abs(commands).max() <= 8.0
    # every command the agent sent was in force for at least one period: the training steps and
    # the evaluations' distinct (random, then policy) actions, at least 150 of each 200-step episode
    distinct = np.unique(commands[np.any(commands != 0, axis=1)], axis=0)
    assert len(distinct) >= TRAINING_STEPS + EVALUATIONS * 150
    measured, _ = replay_on_the_twin(log)
    assert np.array_equal(np.isnan(measured), np.isnan(positions(log)))


def check_sweep_finds_the_twins_steady_states(sweep_csv: Path) -> None:
    """A 2×2 sweep on the bench: the settled points the twin driven directly gives."""
    from tdcr.plant.sweep import steady_state_sweep

    on_bench = np.loadtxt(sweep_csv, delimiter=",", skiprows=1)
    direct = steady_state_sweep(MujocoTwin(TwinConfig.from_dict(TWIN)), n_per_axis=2)
    assert on_bench.shape[0] == 4
    # settled points after a reset each: equal within the averaged tracker noise and creep
    np.testing.assert_allclose(on_bench[:, 2:5], direct.positions_mm, atol=0.5)


PIPELINE_PLANT_STAGE = """
import sys
from dataclasses import replace
from pathlib import Path
from tdcr.experiments.pipeline import PROFILES, STAGES
from tdcr.experiments.runner import run_stages
from tdcr.plant.factory import load_plant_config

profile = replace(PROFILES["quick"], name="bench", sweep_grid=2)
plant_stage = [stage for stage in STAGES if stage.name == "plant"]
run_stages(plant_stage, Path(sys.argv[2]), profile, load_plant_config(Path(sys.argv[1])))
"""


def run_the_pipelines_plant_stage(tmp_path: Path, graph: Graph) -> Path:
    """``tdcr pipeline --config bench.json``'s plant stage on the bench; returns its folder,
    having checked the fidelity report (which reads the twin's true tip) is skipped saying why
    and the bench config is recorded."""
    out = tmp_path / "pipeline"
    command = [sys.executable, "-c", PIPELINE_PLANT_STAGE, str(bench_config(tmp_path, graph)), str(out)]
    process = subprocess.Popen(
        command,
        env=graph.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    code, _, err = finish(process)
    assert code == 0, err
    assert "ground truth" in json.loads((out / "plant" / "characterisation.json").read_text())["skipped"]
    assert json.loads((out / "pipeline_config.json").read_text())["twin"]["kind"] == "bench"
    assert list(json.loads((out / "pipeline.json").read_text())["stages"]) == ["plant"]
    return out / "plant"


def start_long_collect(
    tmp_path: Path, graph: Graph, samples: int = 20_000, **fields
) -> tuple[subprocess.Popen, Path, Recording]:
    """An identification run of ``samples``; returns once its journal holds two flushed seconds."""
    out = tmp_path / "sysid"
    process = tdcr(
        collect_args(bench_config(tmp_path, graph, **fields), out, samples),
        graph.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    path = out / "identification.parquet"

    def journal_rows() -> Recording | None:
        assert process.poll() is None, process.communicate()[1]
        if not journal_path(path).exists():
            return None
        try:
            recording = read_recording(path)
        except RecordingError:  # the journal's header is being written
            return None
        return recording if len(recording) >= 80 else None

    return process, path, wait_for(journal_rows, "80 recorded rows")


def assert_nothing_recorded_lost(path: Path, early: Recording) -> Recording:
    assert not journal_path(path).exists()
    recording = read_recording(path)
    assert not recording.complete
    assert len(recording) >= len(early)
    np.testing.assert_array_equal(recording.commands_mm[: len(early)], early.commands_mm)
    np.testing.assert_array_equal(recording.valid[: len(early)], early.valid)
    return recording
