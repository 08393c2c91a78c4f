"""The bench over ROS 1, for real: a roscore on localhost, the twin served as the bench node
(``tdcr bench serve-twin``) and tdcr's own commands driving it through BenchPlant.

Every process a test starts (roscore, the node, the tdcr command) is stopped by it, also on
failure. Nothing waits for a wall-clock budget: tests wait for events (a file, an exit)
with timeouts that only catch hangs.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import rosgraph

from tdcr.plant import MujocoTwin, TwinConfig
from tdcr.sysid.recording import Recording, RecordingError, journal_path, read_recording

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 300.0
"""Timeout that only catches a hang (a run here takes seconds)."""
TWIN = {"reset_tension_s": 0.5, "reset_settle_s": 0.25}
"""The served twin: a short tension reset, so that resets cost little real time."""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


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
class Ros:
    uri: str
    env: dict[str, str]
    process: subprocess.Popen
    children: dict[str, int]
    """Pids of the master and rosout: roslaunch starts each in a session of its own."""


def node_pids(uri: str) -> dict[str, int] | None:
    """Pids of the master and of rosout once both answer, else None."""
    master = rosgraph.Master("/tdcr_test", master_uri=uri)
    try:
        rosout = xmlrpc.client.ServerProxy(master.lookupNode("/rosout"))
        return {"master": master.getPid(), "rosout": rosout.getPid("/tdcr_test")[2]}
    except (OSError, rosgraph.MasterError):
        return None


def kill_if_ours(pid: int, port: int) -> None:
    """SIGKILL ``pid`` if it still is one of this test's ROS processes (its command names the port)."""
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return
    if str(port) in command or "rosout" in command:
        os.kill(pid, signal.SIGKILL)


@dataclass
class Node:
    process: subprocess.Popen
    log: Path

    def readings(self) -> np.ndarray:
        """The node's log so far (structured array: stamp_s, event, command_*_mm, x/y/z_mm)."""
        lines = self.log.read_text().splitlines(keepends=True)
        complete = "".join(line for line in lines if line.endswith("\n"))
        return np.genfromtxt(io.StringIO(complete), delimiter=",", names=True, dtype=None, encoding=None)


@pytest.fixture
def roscore(tmp_path) -> Iterator[Ros]:
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "ROS_MASTER_URI": uri,
        "ROS_IP": "127.0.0.1",
        "ROS_HOSTNAME": "127.0.0.1",
        "ROS_HOME": str(tmp_path / "ros_home"),
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    with (tmp_path / "roscore.log").open("w") as log:
        process = subprocess.Popen(
            ["roscore", "-p", str(port)],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    children: dict[str, int] = {}
    try:
        wait_for(lambda: process.poll() is not None or node_pids(uri), "roscore", poll_s=0.2)
        assert process.poll() is None, (tmp_path / "roscore.log").read_text()
        children.update(node_pids(uri))
        yield Ros(uri, env, process, children)
    finally:
        stop_group(process)
        for pid in children.values():
            kill_if_ours(pid, port)


@pytest.fixture
def twin_node(roscore, tmp_path) -> Iterator[Node]:
    config = tmp_path / "twin.json"
    config.write_text(json.dumps(TWIN))
    node = Node(None, tmp_path / "node.csv")  # type: ignore[arg-type]
    with (tmp_path / "node.err").open("w") as err:
        node.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tdcr.cli",
                "bench",
                "serve-twin",
                "--config",
                str(config),
                "--log",
                str(node.log),
            ],
            env=roscore.env,
            stderr=err,
            start_new_session=True,
        )
    try:
        wait_for(
            lambda: (
                node.process.poll() is not None or (node.log.exists() and len(node.log.read_text()) > 200)
            ),
            "the twin node to publish",
        )
        assert node.process.poll() is None, (tmp_path / "node.err").read_text()
        yield node
    finally:
        stop_group(node.process)


def bench_config(tmp_path: Path, ros: Ros, **fields) -> Path:
    path = tmp_path / "bench.json"
    values = {"kind": "bench", "master_uri": ros.uri, "connect_timeout_s": HANG_S, "watchdog_s": 5.0}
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


def test_collect_over_ros_matches_the_twin_driven_directly(tmp_path, roscore, twin_node):
    config = bench_config(tmp_path, roscore)
    code, out, err = finish(
        tdcr(
            collect_args(config, tmp_path / "sysid", 240),
            roscore.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
    )
    assert code == 0, err
    assert json.loads(out)["identification"]["samples"] == 240
    log = wait_for(lambda: stopped(twin_node), "the zero command at exit")  # the step run ends at 4 mm
    stop_group(twin_node.process)
    log = twin_node.readings()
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


@pytest.mark.slow
def test_sac_training_over_ros_runs_every_step_on_the_bench(tmp_path, roscore, twin_node):
    config = bench_config(tmp_path, roscore)
    args = [
        *("train", "--backend", "plant", "--config", str(config), "--task", "local", "--steps", "150"),
        *("--evaluations", "2", "--checkpoint-every", "0", "--out", str(tmp_path / "train"), "--json"),
    ]
    code, out, err = finish(tdcr(args, roscore.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    assert code == 0, err
    result = json.loads(out)
    assert result["steps"] == 150 and np.isfinite(result["final_score_mm"])
    assert json.loads((tmp_path / "train" / "run.json").read_text())["spec"]["twin_config"]["kind"] == "bench"
    stop_group(twin_node.process)
    log = twin_node.readings()
    commands = applied(log)
    assert np.abs(commands).max() <= 8.0
    # every command the agent sent was in force for at least one period: 150 training steps and
    # two 200-step evaluations of distinct (random, then policy) actions
    distinct = np.unique(commands[np.any(commands != 0, axis=1)], axis=0)
    assert len(distinct) >= 150 + 2 * 150
    measured, _ = replay_on_the_twin(log)
    assert np.array_equal(np.isnan(measured), np.isnan(positions(log)))


@pytest.mark.slow
def test_a_sweep_on_the_bench_finds_the_twins_steady_states(tmp_path, roscore, twin_node):
    from tdcr.plant.sweep import steady_state_sweep

    config = bench_config(tmp_path, roscore)
    args = [
        "plant",
        "sweep",
        "--config",
        str(config),
        "--grid",
        "2",
        "--out",
        str(tmp_path / "sweep"),
        "--json",
    ]
    code, out, err = finish(tdcr(args, roscore.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    assert code == 0, err
    on_bench = np.loadtxt(tmp_path / "sweep" / "sweep.csv", delimiter=",", skiprows=1)
    direct = steady_state_sweep(MujocoTwin(TwinConfig.from_dict(TWIN)), n_per_axis=2)
    assert json.loads(out)["points"] == 4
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


def test_the_pipelines_plant_stage_runs_on_the_bench_without_the_twins_ground_truth(
    tmp_path, roscore, twin_node
):
    """``tdcr pipeline --config bench.json``'s plant stage: the sweep on the bench, the fidelity
    report (which reads the twin's true tip) skipped and saying why, the bench config recorded."""
    config = bench_config(tmp_path, roscore)
    out = tmp_path / "pipeline"
    command = [sys.executable, "-c", PIPELINE_PLANT_STAGE, str(config), str(out)]
    process = subprocess.Popen(
        command,
        env=roscore.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    code, _, err = finish(process)
    assert code == 0, err
    on_bench = np.loadtxt(out / "plant" / "sweep.csv", delimiter=",", skiprows=1)
    assert on_bench.shape[0] == 4
    assert "ground truth" in json.loads((out / "plant" / "characterisation.json").read_text())["skipped"]
    assert json.loads((out / "pipeline_config.json").read_text())["twin"]["kind"] == "bench"
    assert list(json.loads((out / "pipeline.json").read_text())["stages"]) == ["plant"]


NDI_CLIENT = """
import json, sys, time
import numpy as np
from tdcr.plant.bench import BenchPlant
from tdcr.plant.bench_config import BenchConfig
from tdcr.plant.ndi import NdiPoseSource

class Frames:  # get_frame() in scikit-surgerynditracker's documented layout, a new frame per 25 ms
    def __init__(self):
        self.number = 0
    def get_frame(self):
        time.sleep(0.025)
        self.number += 1
        matrix = np.eye(4)
        matrix[:3, 3] = [self.number, 0.0, -190.0] if self.number % 3 else [np.nan] * 3
        return [1], [time.time()], [float(self.number)], [matrix], [0.1]
    def close(self):
        pass

config = BenchConfig.from_dict({**json.loads(sys.argv[1]), "pose_source": "ndi"})
bench = BenchPlant(config, pose_source=NdiPoseSource(Frames(), config))
readings = [bench.reset()] + [bench.step((1.0, -1.0)) for _ in range(12)]
print(json.dumps([[None if r.position_mm is None else r.position_mm.tolist(), r.tendon_tension_n.tolist()]
                  for r in readings]))
"""


def test_the_tip_read_from_the_tracker_directly_reaches_the_readings(tmp_path, roscore, twin_node):
    fields = {"master_uri": roscore.uri, "connect_timeout_s": HANG_S, "watchdog_s": 5.0}
    code, out, err = finish(
        subprocess.Popen(
            [sys.executable, "-c", NDI_CLIENT, json.dumps(fields)],
            env=roscore.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
    )
    assert code == 0, err
    readings = json.loads(out)
    # each reading is the tracker's next frame (the first went to the start-up): x counts the
    # frames, and every third one is MISSING, an invalid reading
    assert [p for p, _ in readings] == [[n, 0.0, -190.0] if n % 3 else None for n in range(2, 15)]
    assert all(len(tension) == 4 and 0 < tension[0] < 10 for _, tension in readings)  # the node's load cells


def start_long_collect(tmp_path: Path, ros: Ros, **fields) -> tuple[subprocess.Popen, Path, Recording]:
    """A long identification run; returns once its journal holds two flushed seconds."""
    out = tmp_path / "sysid"
    process = tdcr(
        collect_args(bench_config(tmp_path, ros, **fields), out, 20_000),
        ros.env,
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


def stopped(node: Node) -> np.ndarray | None:
    """The node's log once the command in force is zero."""
    log = node.readings()
    return log if np.all(applied(log)[-1] == 0) else None


def running_on(node: Node, lines: int) -> np.ndarray | None:
    """The node's log once it has more than ``lines`` lines."""
    log = node.readings()
    return log if log.size > lines else None


def assert_nothing_recorded_lost(path: Path, early: Recording) -> Recording:
    assert not journal_path(path).exists()
    recording = read_recording(path)
    assert not recording.complete
    assert len(recording) >= len(early)
    np.testing.assert_array_equal(recording.commands_mm[: len(early)], early.commands_mm)
    np.testing.assert_array_equal(recording.valid[: len(early)], early.valid)
    return recording


def test_master_killed_mid_run_stops_the_bench_and_keeps_the_recording(tmp_path, roscore, twin_node):
    process, path, early = start_long_collect(tmp_path, roscore, master_check_s=0.2)
    os.kill(roscore.children["master"], signal.SIGKILL)
    code, _, err = finish(process)
    assert code == 2
    assert [line for line in err.splitlines() if line.startswith("error:")] == [
        f"error: the ROS master at {roscore.uri} stopped answering; "
        "the bench was sent the zero command and stopped"
    ]
    recording = assert_nothing_recorded_lost(path, early)
    # the safe stop reached the bench over the peer-to-peer link that outlives the master
    log = wait_for(lambda: stopped(twin_node), "the zero command")
    last = ticks_of(recording, log)[-1]
    after = applied(log)[last + 1 :]
    assert all(np.all(c == 0) or np.all(c == recording.commands_mm[-1]) for c in after)


def test_stalled_pose_topic_trips_the_watchdog(tmp_path, roscore, twin_node):
    process, path, early = start_long_collect(tmp_path, roscore, watchdog_s=3.0)
    os.kill(twin_node.process.pid, signal.SIGSTOP)
    try:
        code, _, err = finish(process)
    finally:
        os.kill(twin_node.process.pid, signal.SIGCONT)
    assert code == 2
    assert "tracker is silent" in err and "/tdcr/tip_pose" in err
    recording = assert_nothing_recorded_lost(path, early)
    # the node, running again, holds the zero command the watchdog sent
    lines = len(twin_node.readings())
    log = wait_for(lambda: running_on(twin_node, lines + 40), "the node to run on")
    assert np.all(applied(log)[lines + 40 :] == 0)
    assert np.all(recording.commands_mm[-1] == applied(log)[ticks_of(recording, log)[-1] + 1])


def test_no_master_is_a_clear_error(tmp_path):
    config = tmp_path / "bench.json"
    config.write_text(json.dumps({"kind": "bench", "master_uri": f"http://127.0.0.1:{free_port()}"}))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    code, _, err = finish(
        tdcr(collect_args(config, tmp_path / "out", 100), env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    )
    assert code == 2
    assert "no ROS master answers at http://127.0.0.1:" in err
    assert not (tmp_path / "out" / "identification.parquet").exists()
