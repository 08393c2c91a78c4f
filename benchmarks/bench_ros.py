"""The bench bridge's added latency per 40 Hz step: the twin in-process vs over ROS 1 vs ROS 2.

One run measures the three one after another, each in a process of its own (one process
speaks one ROS), driving the plant through the safety layer with the square-wave excitation
for ``--samples`` readings at the twin's 40 Hz in real time:

- ``twin``: the MuJoCo twin in the process, paced to real time (each step waits for its
  period's end, then steps the twin): no bridge, the baseline.
- ``ros1``: a ``roscore`` on a free localhost port, ``tdcr bench serve-twin`` as the bench,
  :class:`BenchPlant` over rospy.
- ``ros2``: ``tdcr bench serve-twin --ros 2`` in a ROS 2 domain of its own with discovery on
  localhost only, :class:`BenchPlant` over rclpy and Fast DDS.

**Added latency** of a step: from the moment its reading exists (the twin returned it; the
node stamped and published it) to the moment the controller holds it (``step`` returned),
both on this machine's clock. Also per transport: the reading rate, BenchPlant's deadline
misses and skipped readings, and the time a ``step`` call waits (≈ one period when on time).
Prints one JSON object, ``{"samples": ..., "transports": {"twin": ..., "ros1": ..., "ros2": ...}}``.

    python benchmarks/bench_ros.py --samples 4800
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tdcr.plant import MujocoTwin, Plant, TwinConfig
from tdcr.plant.bench import BenchPlant
from tdcr.plant.bench_config import BenchConfig
from tdcr.plant.bench_ros2 import claimed_domain
from tdcr.plant.bench_wire import use_ros
from tdcr.plant.safety import SafePlant, SafetyConfig
from tdcr.sysid.excitation import ExcitationConfig, excitation_commands

ROOT = Path(__file__).resolve().parents[1]
TRANSPORTS = ("twin", "ros1", "ros2")
TWIN = {"reset_tension_s": 0.5, "reset_settle_s": 0.25}
"""The served twin: a short tension reset."""
START_S = 120.0
"""Longest wait for a master or a node to come up (a hang, not a measurement)."""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start(command: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with log.open("w") as out:
        return subprocess.Popen(
            command, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(30)


def statistics_ms(seconds: list[float]) -> dict[str, float]:
    values = np.array(seconds) * 1000.0
    return {
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


class PacedTwin(Plant):
    """The twin in-process at its tracker rate: ``step`` waits for its period's end, then steps
    the twin (the served node's loop without the node). ``produced_s``: when the last reading
    came out."""

    def __init__(self) -> None:
        config = TwinConfig.from_dict(TWIN)
        self.twin = MujocoTwin(config)
        self.period_s = config.control_period_s
        self.produced_s = 0.0
        self._due = 0.0

    @property
    def limits(self):
        return self.twin.limits

    def reset(self):
        reading = self.twin.reset()
        self._due, self.produced_s = time.monotonic(), time.time()
        return reading

    def step(self, command):
        self._due += self.period_s
        time.sleep(max(0.0, self._due - time.monotonic()))
        reading = self.twin.step(command)
        self.produced_s = time.time()
        return reading


def wait_for_master() -> None:
    use_ros(1)
    import rosgraph

    deadline = time.monotonic() + START_S
    while not rosgraph.is_master_online():
        if time.monotonic() > deadline:
            sys.exit(f"bench_ros: no ROS master after {START_S} s")
        time.sleep(0.1)


@contextlib.contextmanager
def bench_on(transport: str, folder: Path) -> Iterator[tuple]:
    """(plant, BenchPlant or None, the time a reading came out) for ``transport``; its graph
    and node run until the block ends."""
    if transport == "twin":
        paced = PacedTwin()
        yield paced, None, lambda reading: paced.produced_s
        return
    twin = folder / "twin.json"
    twin.write_text(json.dumps(TWIN))
    serve = [sys.executable, "-m", "tdcr.cli", "bench", "serve-twin", "--config", str(twin)]
    os.environ.update(ROS_HOME=str(folder / "ros_home"))
    with contextlib.ExitStack() as stack:
        if transport == "ros1":
            port = free_port()
            os.environ.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1")
            stack.callback(
                stop, start(["roscore", "-p", str(port)], dict(os.environ), folder / "roscore.log")
            )
            wait_for_master()
            config = BenchConfig(connect_timeout_s=START_S)
        else:
            domain = stack.enter_context(claimed_domain())
            # discovery on localhost only: nothing of this benchmark leaves the machine
            os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="")
            os.environ.pop("ROS_LOCALHOST_ONLY", None)
            serve += ["--ros", "2", "--domain-id", str(domain)]
            config = BenchConfig(ros=2, domain_id=domain, connect_timeout_s=START_S)
        stack.callback(stop, start(serve, dict(os.environ), folder / "node.log"))
        bench = BenchPlant(config)
        stack.callback(bench.close)
        yield bench, bench, lambda reading: bench.origin_s + reading.time_s


def measure(transport: str, samples: int) -> dict:
    """Drive ``transport``'s plant through the safety layer for ``samples`` readings."""
    folder = Path(tempfile.mkdtemp(prefix=f"bench_ros_{transport}_"))
    commands = excitation_commands(ExcitationConfig(kind="square", seed=0), samples, 40.0, n_commands=2)
    with bench_on(transport, folder) as (inner, bench, produced_s):
        plant = SafePlant(inner, SafetyConfig(max_step_mm=16.0))
        inner.limits  # noqa: B018  (the bench's default workspace is measured once, before timing)
        plant.reset()
        waits, latencies, times = [], [], []
        for command in commands:
            started = time.perf_counter()
            reading = plant.step(command)
            held = time.time()
            waits.append(time.perf_counter() - started)
            latencies.append(held - produced_s(reading))
            times.append(reading.time_s)
        return {
            "reading_rate_hz": (len(times) - 1) / (times[-1] - times[0]),
            "deadline_misses": bench.deadline_misses if bench else 0,
            "skipped_readings": bench.skipped_readings if bench else 0,
            "added_latency_ms": statistics_ms(latencies),
            "step_wait_ms": statistics_ms(waits),
            "safety_interventions": dict(plant.interventions),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=4800)
    parser.add_argument(
        "--transport", choices=TRANSPORTS, default=None, help="Measure this one only (in this process)."
    )
    args = parser.parse_args()
    if args.transport is not None:
        print(json.dumps(measure(args.transport, args.samples)))
        return
    results = {}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    for transport in TRANSPORTS:  # one process each: a process speaks one ROS
        command = [sys.executable, __file__, "--samples", str(args.samples), "--transport", transport]
        child = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
        if child.returncode != 0:
            sys.exit(f"bench_ros: the {transport} run failed:\n{child.stderr[-4000:]}")
        results[transport] = json.loads(child.stdout.strip().splitlines()[-1])
    print(json.dumps({"samples": args.samples, "transports": results}))


if __name__ == "__main__":
    main()
