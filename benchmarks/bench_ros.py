"""The bench bridge over a real ROS master: rate, deadline misses and step latency.

Starts a ``roscore`` on a free localhost port and ``tdcr bench serve-twin`` (the twin as the
bench node, 40 Hz real time), then drives a :class:`BenchPlant` through the safety layer
with the square-wave excitation for ``--samples`` readings and prints one JSON object: the
achieved reading rate, deadline misses and skipped readings (BenchPlant's counters) and the
time a ``step`` call waits for its reading (≈ one period when on time).

    python benchmarks/bench_ros.py --samples 4800
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start(command: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with log.open("w") as out:
        return subprocess.Popen(
            command, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=4800)
    args = parser.parse_args()
    port = free_port()
    folder = Path(tempfile.mkdtemp(prefix="bench_ros_"))
    os.environ.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=str(folder / "ros_home")
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    processes = [start(["roscore", "-p", str(port)], env, folder / "roscore.log")]
    try:
        import rosgraph

        from tdcr.plant.bench import BenchPlant
        from tdcr.plant.bench_config import BenchConfig
        from tdcr.plant.safety import SafePlant, SafetyConfig
        from tdcr.sysid.excitation import ExcitationConfig, excitation_commands

        deadline = time.monotonic() + 120.0
        while not rosgraph.is_master_online() and time.monotonic() < deadline:
            time.sleep(0.1)
        twin = folder / "twin.json"
        twin.write_text(json.dumps({"reset_tension_s": 0.5, "reset_settle_s": 0.25}))
        serve = [sys.executable, "-m", "tdcr.cli", "bench", "serve-twin", "--config", str(twin)]
        processes.append(start(serve, env, folder / "node.log"))
        bench = BenchPlant(BenchConfig(connect_timeout_s=120.0))
        plant = SafePlant(bench, SafetyConfig(max_step_mm=16.0))
        commands = excitation_commands(
            ExcitationConfig(kind="square", seed=0), args.samples, 40.0, n_commands=2
        )
        plant.reset()
        waits, times = [], []
        for command in commands:
            started = time.perf_counter()
            reading = plant.step(command)
            waits.append(time.perf_counter() - started)
            times.append(reading.time_s)
        bench.close()
        waits_ms = np.array(waits) * 1000
        print(
            json.dumps(
                {
                    "samples": args.samples,
                    "reading_rate_hz": (len(times) - 1) / (times[-1] - times[0]),
                    "deadline_misses": bench.deadline_misses,
                    "skipped_readings": bench.skipped_readings,
                    "step_wait_ms": {
                        "median": float(np.median(waits_ms)),
                        "p99": float(np.percentile(waits_ms, 99)),
                        "max": float(waits_ms.max()),
                    },
                    "safety_interventions": dict(plant.interventions),
                }
            )
        )
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
                process.wait(30)


if __name__ == "__main__":
    main()
