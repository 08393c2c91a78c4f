"""Software in the loop: the MuJoCo twin behind exactly the bench's topics and service.

``tdcr bench serve-twin`` runs :func:`serve_twin`: a ROS node that steps the twin in real
time at its tracker rate and speaks the interface of :mod:`tdcr.plant.bench_config`, so
the whole chain (BenchPlant, safety layer, recordings, training) runs against a real ROS 1
master or ROS 2 graph with no hardware (the ROS-specific part: the node links of
:mod:`tdcr.plant.bench_ros1` and :mod:`tdcr.plant.bench_ros2`). Each period it waits for
the period's end, steps the twin with the latest command received, and publishes
``tendon_state`` and then ``tip_pose`` (same stamp). The twin's tracker noise and dropouts
appear as they would from the bench: noisy positions and invalid (NaN) samples. A
``reset_tension`` call runs the twin's tension-controlled reset, which takes its simulated
time (``reset_tension_s + reset_settle_s``) in real time too, and answers when its first
reading is out.

The optional log (CSV, one line per published reading, flushed as it goes) is for checks:
the ROS stamp, ``reset`` or ``step``, the command in force and the published position.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from tdcr.plant.bench_config import BenchConfig
from tdcr.plant.bench_wire import stamp_seconds
from tdcr.plant.config import TwinConfig
from tdcr.plant.interface import Channels, Reading
from tdcr.plant.twin import MujocoTwin

ANTAGONISTS = {"A": "D", "B": "C"}
"""The thesis's pairs: tendon A is pulled against D, B against C (a twin's tendons carry a
section suffix: A1 against D1)."""


def twin_bench_config(channels: Channels) -> BenchConfig:
    """The bench config (tendon order and pairs) that drives a twin of these channels: each
    motor is named after the tendon it pulls, its antagonist by :data:`ANTAGONISTS`."""
    pairs = tuple((name, ANTAGONISTS[name[0]] + name[1:]) for name in channels.command_names)
    return BenchConfig(tendons=channels.tendons, pairs=pairs)


def log_columns(channels: Channels) -> tuple[str, ...]:
    """Columns of the node's log: stamp, event, the command in force, the published tip."""
    return (
        "stamp_s",
        "event",
        *(f"command_{c.lower()}_mm" for c in channels.command_names),
        "x_mm",
        "y_mm",
        "z_mm",
    )


_REBASE_PERIODS = 4
"""Periods behind schedule (e.g. the node was stopped) after which the clock is rebased."""


class TwinBenchNode:
    """The twin as a bench node (see the module docstring); :meth:`serve` runs it."""

    def __init__(
        self,
        config: TwinConfig,
        namespace: str = "/tdcr",
        log_path: Path | None = None,
        ros: int = 1,
        connection: str | int | None = None,
    ) -> None:
        """``ros``: 1 or 2; ``connection``: the ROS 1 master URI or the ROS 2 domain id (None:
        ``ROS_MASTER_URI`` or ``ROS_DOMAIN_ID``)."""
        self.twin = MujocoTwin(config)
        self.bench = twin_bench_config(self.twin.channels)
        """The tendon order and pairs this node speaks (a client's bench config must agree)."""
        self.period_s = config.control_period_s
        self.overruns = 0
        """Periods the node itself finished late (it could not keep real time)."""
        self._zero = np.zeros(self.twin.channels.n_commands)
        self._command = self._zero.copy()
        self._reset_requested = threading.Event()
        self._reset_done = threading.Event()
        self._log: IO[str] | None = None
        if log_path is not None:
            self._log = Path(log_path).open("w", buffering=1)  # noqa: SIM115  (open for the node's life)
            self._log.write(",".join(log_columns(self.twin.channels)) + "\n")
        if ros == 1:
            from tdcr.plant.bench_ros1 import Ros1NodeLink as Link
        else:
            from tdcr.plant.bench_ros2 import Ros2NodeLink as Link
        self._link = Link(namespace, connection, self._on_command, self._on_reset)

    def _on_command(self, message: Any) -> None:
        """Keep a well-formed command (each pair pulled and released by as much, e.g.
        [A, B, -B, -A]); anything else is logged and ignored."""
        values = np.asarray(message.data, dtype=float)
        tendons = self.bench.tendons
        well_formed = values.shape == (len(tendons),) and np.all(np.isfinite(values))
        command = values[[tendons.index(pulled) for pulled, _ in self.bench.pairs]] if well_formed else None
        if command is None or not np.allclose(self.bench.tendon_displacements(command), values):
            self._link.warn(
                f"ignored a command that is not one antagonistic pull per motor (mm): {values.tolist()}"
            )
            return
        self._command = command

    def _on_reset(self) -> tuple[bool, str]:
        """Have the serving loop run a tension reset; (success, message) once it has."""
        self._reset_done.clear()
        self._reset_requested.set()
        done = self._reset_done.wait(60.0)
        return done, "tension reset done" if done else "reset timed out"

    def _publish(self, reading: Reading, event: str) -> None:
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        stamp = self._link.now()
        tendons = JointState(name=list(self.bench.tendons))
        tendons.header.stamp = stamp
        tendons.position = (reading.tendon_displacement_mm / 1000.0).tolist()
        tendons.effort = reading.tendon_tension_n.tolist()
        pose = PoseStamped()
        pose.header.stamp = stamp
        pose.header.frame_id = "tdcr_base"
        tip = reading.position_mm[: self.twin.channels.goal_width] if reading.valid else None
        position = np.full(3, np.nan) if tip is None else tip  # a pose is one 3-D point: the tip
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (position / 1000.0).tolist()
        pose.pose.orientation.w = 1.0 if reading.valid else float("nan")
        self._link.publish(tendons, pose)
        if self._log is not None:
            values = [stamp_seconds(stamp), event, *self._applied, *position]
            self._log.write(",".join(str(v) for v in values) + "\n")

    def serve(self, stop: threading.Event) -> None:
        """Publish readings in real time until ``stop`` is set or ROS shuts down."""
        self._applied = self._zero.copy()
        reading, event = self.twin.reset(), "reset"
        origin = time.monotonic() - self.twin.time_s
        while not stop.is_set() and self._link.running():
            due = origin + self.twin.time_s
            if event == "step":
                due += self.period_s
            lag = time.monotonic() - due
            if lag > 0:
                self.overruns += 1
                if lag > _REBASE_PERIODS * self.period_s:
                    origin += lag
            else:
                stop.wait(-lag)
            if event == "reset":
                self._applied = self._zero.copy()
                self._publish(reading, event)
                self._reset_done.set()
            else:
                self._applied = self._command.copy()
                self._publish(self.twin.step(self._applied), event)
            if self._reset_requested.is_set():
                self._reset_requested.clear()
                self._command = self._zero.copy()
                reading, event = self.twin.reset(), "reset"
            else:
                event = "step"

    def close(self) -> None:
        """Withdraw the topics and the service; close the log."""
        self._link.close()
        if self._log is not None:
            self._log.close()


def serve_twin(
    config: TwinConfig,
    stop: threading.Event,
    namespace: str = "/tdcr",
    connection: str | int | None = None,
    log_path: Path | None = None,
    on_ready=None,
    ros: int = 1,
) -> None:
    """Run the twin as a bench node until ``stop`` is set (``connection``: the ROS 1 master or
    the ROS 2 domain id, see :class:`TwinBenchNode`)."""
    node = TwinBenchNode(config, namespace, log_path, ros, connection)
    try:
        if on_ready is not None:
            on_ready(node)
        node.serve(stop)
    finally:
        node.close()
