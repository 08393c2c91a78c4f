"""The bench over ROS 2, for real: the twin served as a ROS 2 bench node (``tdcr bench
serve-twin --ros 2``) in a process of its own and tdcr's commands driving it through
BenchPlant over rclpy and Fast DDS.

Each test has a ROS 2 domain of its own (claimed with a lock file, so parallel workers and
other runs on this machine never see each other) and discovery on localhost only
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: no packet leaves the machine). The checks
shared with ROS 1 are in tests/bench_graph.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from bench_graph import (
    Graph,
    Node,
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
    served_twin,
    start_long_collect,
    stopped,
    wait_for,
)

from tdcr.plant.bench_ros2 import claimed_domain
from tdcr.sysid.recording import read_recording

LOCALHOST_ONLY = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": ""}
"""Discovery on this machine only (ROS 2 Jazzy's setting; the older ROS_LOCALHOST_ONLY is dropped)."""


@pytest.fixture
def domain(tmp_path) -> Iterator[Graph]:
    """A ROS 2 graph in a domain no other test holds; the bench config names the domain."""
    with claimed_domain() as domain_id:
        env = process_env(tmp_path, ROS_DOMAIN_ID=str(domain_id), **LOCALHOST_ONLY)
        env.pop("ROS_LOCALHOST_ONLY", None)
        yield Graph(env, {"ros": 2, "domain_id": domain_id}, ("--ros", "2"))


@pytest.fixture
def twin_node(domain, tmp_path) -> Iterator[Node]:
    with served_twin(tmp_path, domain) as node:
        yield node


def test_collect_over_ros2_matches_the_twin_driven_directly(tmp_path, domain, twin_node):
    check_collect_matches_the_twin(tmp_path, domain, twin_node)


@pytest.mark.slow
def test_sac_training_over_ros2_runs_every_step_on_the_bench(tmp_path, domain, twin_node):
    check_training_runs_every_step_on_the_bench(tmp_path, domain, twin_node)


@pytest.mark.slow
def test_the_pipelines_plant_stage_over_ros2_sweeps_the_twins_steady_states(tmp_path, domain, twin_node):
    """The pipeline's plant stage on a ROS 2 bench: its sweep finds the steady states of the
    twin driven directly, and the twin-only fidelity report is skipped saying why."""
    stage = run_the_pipelines_plant_stage(tmp_path, domain)
    check_sweep_finds_the_twins_steady_states(stage / "sweep.csv")


WATCHDOG_S = 1.0
"""The kill test's watchdog: short, so the stop comes quickly."""


def test_the_node_killed_mid_run_trips_the_watchdog_and_the_run_resumes(tmp_path, domain, twin_node):
    """SIGKILL of the bench node: no reading for ``watchdog_s``, so BenchTimeoutError (one line,
    exit 2), the recording closed with every row read; ``--resume`` on a new node finishes it."""
    samples = 240
    process, path, early = start_long_collect(tmp_path, domain, samples, watchdog_s=WATCHDOG_S)
    os.kill(twin_node.process.pid, signal.SIGKILL)
    killed = time.monotonic()
    code, _, err = finish(process)
    stopped_after_s = time.monotonic() - killed
    assert code == 2
    assert [line for line in err.splitlines() if line.startswith("error:")] == [
        f"error: no tracker reading on /tdcr/tip_pose for {WATCHDOG_S} s: the tracker is silent; "
        "the bench was sent the zero command and stopped"
    ]
    # the watchdog fired, not a hang: the run stopped once the watchdog's time was up (plus the
    # time to close the recording and leave, well under the 4-s-per-100-readings pace it ran at)
    assert WATCHDOG_S <= stopped_after_s < WATCHDOG_S + 10.0
    interrupted = assert_nothing_recorded_lost(path, early)
    assert len(interrupted) < samples
    # a new node (the bench back up), and the same command with --resume finishes the run
    with served_twin(tmp_path, domain, "node2") as node:
        args = collect_args(
            bench_config(tmp_path, domain, watchdog_s=WATCHDOG_S), tmp_path / "sysid", samples
        )
        code, out, err = run_tdcr([*args, "--resume"], domain)
        assert code == 0, err
        assert json.loads(out)["identification"]["samples"] == samples
        resumed = read_recording(path)
        assert resumed.complete and len(resumed) == samples
        # the rows read before the kill are kept as they were
        np.testing.assert_array_equal(resumed.commands_mm[: len(interrupted)], interrupted.commands_mm)
        np.testing.assert_array_equal(resumed.valid[: len(interrupted)], interrupted.valid)
        # the rows after them came from the new node: each valid one is one of its published readings
        log = node.readings()
        published = np.stack([log["x_mm"], log["y_mm"], log["z_mm"]], axis=1)
        published = published[~np.isnan(published[:, 0])]
        later = resumed.positions_mm[len(interrupted) :][resumed.valid[len(interrupted) :]]
        distance = np.abs(later[:, None, :] - published[None, :, :]).max(axis=2).min(axis=1)
        assert len(later) > 0 and distance.max() < 1e-9  # (mm → m on the wire → mm: rounding only)
        wait_for(lambda: stopped(node), "the zero command at the resumed run's exit")


def test_no_ros2_bench_is_a_clear_error(tmp_path, domain):
    """No node in the domain: one line naming the topic and the domain, exit 2, nothing written."""
    config = bench_config(tmp_path, domain, connect_timeout_s=1.0)
    code, _, err = run_tdcr(collect_args(config, tmp_path / "out", 100), domain)
    assert code == 2
    assert [line for line in err.splitlines() if line.startswith("error:")] == [
        f"error: nothing subscribes to /tdcr/command after 1.0 s in ROS 2 domain "
        f"{domain.fields['domain_id']}: is the bench node running?"
    ]
    assert not (tmp_path / "out" / "identification.parquet").exists()


ONE_PROCESS_ONE_ROS = """
import sys
from tdcr.plant.bench_wire import CLIENT_LIBRARY, use_ros
version = int(sys.argv[1])
use_ros(version)
import std_msgs.msg
use_ros(version)  # again: the same ROS is fine
print(std_msgs.msg.Float64MultiArray.__module__, sys.modules[CLIENT_LIBRARY[version]].__name__)
try:
    use_ros(3 - version)
except Exception as error:
    print(type(error).__name__, error)
"""


@pytest.mark.parametrize(
    ("version", "message_module"),
    [(1, "std_msgs.msg._Float64MultiArray rospy"), (2, "std_msgs.msg._float64_multi_array rclpy")],
)
def test_one_process_speaks_one_ros(tmp_path, version, message_module):
    """ROS 1 and ROS 2 ship ``std_msgs`` and friends under the same names: a process that took
    one version's messages gets that version's classes (genpy's or rosidl's) and is refused the other."""
    process = subprocess.run(
        [sys.executable, "-c", ONE_PROCESS_ONE_ROS, str(version)],
        env=process_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert process.returncode == 0, process.stderr
    classes, refusal = process.stdout.splitlines()
    assert classes == message_module
    assert refusal.startswith(f"BenchConnectionError this process already uses ROS {version}'s ")
    assert "std_msgs" in refusal
    assert refusal.endswith(f": one process speaks one ROS, run ROS {3 - version} in another")


A_LINK_THAT_FAILS = """
from tdcr.plant.bench_ros2 import Ros2Session
session = Ros2Session("tdcr_failing_link", None, print)
try:
    with session.closed_on_failure():
        raise ValueError("a topic name ROS 2 refuses")
except ValueError:
    pass
print(session.context.ok(), session.executor.get_nodes())
"""


def test_a_link_that_fails_while_making_its_topics_leaves_no_node_behind(tmp_path, domain):
    """The session is closed when making a link's topics fails: its context is shut down and its
    executor holds no node."""
    process = subprocess.run(
        [sys.executable, "-c", A_LINK_THAT_FAILS], env=domain.env, capture_output=True, text=True, timeout=120
    )
    assert process.returncode == 0, process.stderr
    assert process.stdout.split() == ["False", "[]"]
