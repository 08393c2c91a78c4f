"""The bench over ROS 1, for real: a roscore on localhost, the twin served as the bench node
(``tdcr bench serve-twin``) and tdcr's own commands driving it through BenchPlant.

The checks that hold over either ROS are in tests/bench_graph.py (ROS 2's tests run them too);
here: the graph (roscore), and what only ROS 1 has (a master to lose).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import xmlrpc.client
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import rosgraph
from bench_graph import (
    HANG_S,
    Graph,
    Node,
    applied,
    assert_nothing_recorded_lost,
    bench_config,
    check_collect_matches_the_twin,
    check_sweep_finds_the_twins_steady_states,
    check_training_runs_every_step_on_the_bench,
    collect_args,
    finish,
    process_env,
    run_tdcr,
    run_the_pipelines_plant_stage,
    running_on,
    served_twin,
    start_long_collect,
    stop_group,
    stopped,
    tdcr,
    ticks_of,
    wait_for,
)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@dataclass
class Ros(Graph):
    """A roscore's graph; ``children``: the master and rosout (roslaunch starts each in a
    session of its own)."""

    uri: str = ""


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


@pytest.fixture
def roscore(tmp_path) -> Iterator[Ros]:
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    env = process_env(tmp_path, ROS_MASTER_URI=uri, ROS_IP="127.0.0.1", ROS_HOSTNAME="127.0.0.1")
    with (tmp_path / "roscore.log").open("w") as log:
        process = subprocess.Popen(
            ["roscore", "-p", str(port)],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    ros = Ros(env, {"master_uri": uri}, uri=uri)
    try:
        wait_for(lambda: process.poll() is not None or node_pids(uri), "roscore", poll_s=0.2)
        assert process.poll() is None, (tmp_path / "roscore.log").read_text()
        ros.children.update(node_pids(uri))
        yield ros
    finally:
        stop_group(process)
        for pid in ros.children.values():
            kill_if_ours(pid, port)


@pytest.fixture
def twin_node(roscore, tmp_path) -> Iterator[Node]:
    with served_twin(tmp_path, roscore) as node:
        yield node


def test_collect_over_ros_matches_the_twin_driven_directly(tmp_path, roscore, twin_node):
    check_collect_matches_the_twin(tmp_path, roscore, twin_node)


@pytest.mark.slow
def test_sac_training_over_ros_runs_every_step_on_the_bench(tmp_path, roscore, twin_node):
    check_training_runs_every_step_on_the_bench(tmp_path, roscore, twin_node)


@pytest.mark.slow
def test_a_sweep_on_the_bench_finds_the_twins_steady_states(tmp_path, roscore, twin_node):
    args = ["plant", "sweep", "--config", str(bench_config(tmp_path, roscore)), "--grid", "2"]
    code, out, err = run_tdcr([*args, "--out", str(tmp_path / "sweep"), "--json"], roscore)
    assert code == 0, err
    assert json.loads(out)["points"] == 4
    check_sweep_finds_the_twins_steady_states(tmp_path / "sweep" / "sweep.csv")


def test_the_pipelines_plant_stage_runs_on_the_bench_without_the_twins_ground_truth(
    tmp_path, roscore, twin_node
):
    """``tdcr pipeline --config bench.json``'s plant stage: the sweep on the bench, the fidelity
    report (which reads the twin's true tip) skipped and saying why, the bench config recorded."""
    stage = run_the_pipelines_plant_stage(tmp_path, roscore)
    assert np.loadtxt(stage / "sweep.csv", delimiter=",", skiprows=1).shape[0] == 4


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
    env = process_env(tmp_path)
    code, _, err = finish(
        tdcr(collect_args(config, tmp_path / "out", 100), env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    )
    assert code == 2
    assert "no ROS master answers at http://127.0.0.1:" in err
    assert not (tmp_path / "out" / "identification.parquet").exists()
