"""The real bench as a :class:`Plant`, over ROS 1 (rospy and a master) or ROS 2 (rclpy).

Topics, service and message types: the table in :mod:`tdcr.plant.bench_config`; the bench
config's ``ros`` picks the link that carries them (:class:`tdcr.plant.bench_ros1.Ros1Link`,
:class:`tdcr.plant.bench_ros2.Ros2Link`). Everything below is the same for both.

Synchronisation is the thesis's: the plant acts right after a tracker reading. ``step``
publishes the command at once (it is in force during the next tracker period) and
returns the first reading that arrives after it was sent: one step of delay, as on the
twin. A command sent after the next reading had already arrived missed its slot: counted
in :attr:`BenchPlant.deadline_misses`, the readings it missed in ``skipped_readings``.

Faults stop the bench (a zero command, which the firmware holds) and raise a
:class:`PlantError` with what happened: no tracker reading or tendon state for
``watchdog_s`` (:class:`BenchTimeoutError`), a ROS 1 master that stops answering (checked
every ``master_check_s``) or a failed reset (:class:`BenchConnectionError`).
The safety layer (:class:`tdcr.plant.safety.SafePlant`) goes in front like for any plant.

One process speaks one ROS (:func:`tdcr.plant.bench_wire.use_ros`); rospy allows one node
per process, so every ROS 1 BenchPlant of a process shares it, while each ROS 2 one has its
own context and executor thread.
"""

from __future__ import annotations

import atexit
import contextlib
import threading
import time
from typing import Any

import numpy as np

from tdcr.plant.bench_config import BenchConfig, BenchConnectionError, BenchTimeoutError
from tdcr.plant.bench_wire import command_message, pose_position_mm, stamp_seconds
from tdcr.plant.interface import (
    Plant,
    PlantError,
    PlantLimits,
    PlantNotReadyError,
    Reading,
    check_command,
)


class BenchPlant(Plant):
    """The thesis's bench behind the plant protocol (see the module docstring).

    It cannot return to its initial state (``restorable`` is False): its stiction and creep
    are physical, so a seeded env reset on the bench only re-seeds the env's generator.

    Args:
        config: how to reach the bench; see :class:`BenchConfig`.
        pose_source: an object with ``next_sample(timeout_s) -> (time_s, skipped, position)``
            and ``close()`` to read the tracker directly (``pose_source="ndi"`` builds
            :class:`tdcr.plant.ndi.NdiPoseSource`); None: the ``tip_pose`` topic.
    """

    def __init__(self, config: BenchConfig | None = None, pose_source: Any = None) -> None:
        self.config = config or BenchConfig()
        self.clip_count = 0
        self.deadline_misses = 0
        """Commands that were sent after their tracker period had already ended."""
        self.skipped_readings = 0
        """Tracker readings that came and went while no command answered them."""
        self._ready = False
        self._fault: str | None = None
        self._closed = threading.Event()
        self._arrived = threading.Condition()
        self._pose_count = 0
        self._pose: tuple[float, np.ndarray | None] | None = None
        self._tendons: tuple[float, float, np.ndarray, np.ndarray] | None = None
        self._limits: PlantLimits | None = None
        if pose_source is None and self.config.pose_source == "ndi":
            from tdcr.plant.ndi import NdiPoseSource, open_tracker

            pose_source = NdiPoseSource(open_tracker(self.config), self.config)
        self._pose_source = pose_source
        if self.config.ros == 1:
            from tdcr.plant.bench_ros1 import Ros1Link as Link
        else:
            from tdcr.plant.bench_ros2 import Ros2Link as Link
        on_pose = self._on_pose if pose_source is None else None
        self._link = Link(self.config, self._on_tendons, on_pose, self._on_fault)
        try:
            self._connect()
            self._origin_s = self._wait_pose(0, self.config.connect_timeout_s, "first tracker reading")[0]
        except BaseException:
            self._link.close()
            raise
        atexit.register(self.close)  # a finished run leaves the bench at zero, not at its last command

    @property
    def origin_s(self) -> float:
        """The stamp (s, the bench's clock) of the first tracker reading; readings' ``time_s``
        count from it, so ``origin_s + reading.time_s`` is a reading's own stamp."""
        return self._origin_s

    # --- protocol -----------------------------------------------------------------------
    @property
    def limits(self) -> PlantLimits:
        """The configured limits; the workspace is the default twin's unless configured."""
        if self._limits is None:
            workspace = self.config.workspace_mm
            if workspace is None:
                from tdcr.plant.config import TwinConfig
                from tdcr.plant.twin import measure_workspace

                workspace = measure_workspace(TwinConfig())
            self._limits = PlantLimits(
                self.config.rate_hz,
                self.config.tendon_limit_mm,
                self.config.tension_limit_n,
                dict(workspace),
                self.config.channels,
            )
        return self._limits

    def reset(self) -> Reading:
        """Call the bench's tension reset; return the first reading after it finished."""
        self._check_fault()
        success, message = self._call_reset()
        if not success:
            self._stop()
            raise PlantError(f"the bench's tension reset failed: {message or 'no reason given'}")
        with self._arrived:
            after = self._pose_count
        zero = np.zeros(len(self.config.pairs))
        self._link.publish(command_message(zero, self.config))
        self._ready = True
        return self._read(after, zero, False)

    def step(self, command: object) -> Reading:
        """Publish the command now; return the next tracker reading (one period later)."""
        self._check_fault()
        if not self._ready:
            raise PlantNotReadyError(
                "call reset() before step(): the bench has no displacement zero (or was stopped)"
            )
        sent, clipped = check_command(command, self.config.tendon_limit_mm, False, self.limits.channels)
        self.clip_count += int(clipped)
        with self._arrived:
            late = self._pose_count - self._answered
            after = self._pose_count
        if late > 0:
            self.deadline_misses += 1
            self.skipped_readings += late
        self._link.publish(command_message(sent, self.config))
        return self._read(after, sent, clipped)

    def close(self) -> None:
        """Send the zero command and let it go out, then leave the ROS graph (also at exit)."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._stop()
        self._link.close()
        if self._pose_source is not None:
            self._pose_source.close()

    # --- internals ------------------------------------------------------------------------
    _answered = 0
    """Count of the tracker reading the last step or reset returned."""

    def _connect(self) -> None:
        """Wait for the bench: a subscriber of the command, the reset service, a tendon state."""
        topics, timeout = self.config.topics, self.config.connect_timeout_s
        deadline = time.monotonic() + timeout
        self._link.wait_for_bench(deadline)
        with self._arrived:
            left = max(0.1, deadline - time.monotonic())
            if not self._arrived.wait_for(lambda: self._tendons is not None, left):
                raise BenchConnectionError(f"no message on {topics['tendon_state']} within {timeout} s")

    def _on_pose(self, message: Any) -> None:
        with self._arrived:
            self._pose = (stamp_seconds(message.header.stamp), pose_position_mm(message))
            self._pose_count += 1
            self._arrived.notify_all()

    def _on_tendons(self, message: Any) -> None:
        displacement = np.asarray(message.position, dtype=float) * 1000.0
        tension = np.asarray(message.effort, dtype=float)
        with self._arrived:
            tendons = self.config.tendons
            if displacement.shape != (len(tendons),) or tension.shape != (len(tendons),):
                self._fault = (
                    f"{self.config.topics['tendon_state']} carried {displacement.size} displacements and "
                    f"{tension.size} tensions, expected {len(tendons)} of each (tendons {', '.join(tendons)})"
                )
                self._arrived.notify_all()
                return
            self._tendons = (stamp_seconds(message.header.stamp), time.monotonic(), displacement, tension)
            self._arrived.notify_all()

    def _on_fault(self, what: str) -> None:
        """The link lost the bench (a dead ROS 1 master, a stopped executor): the next call raises."""
        with self._arrived:
            self._fault = what
            self._arrived.notify_all()

    def _stop(self) -> None:
        """Best-effort safe stop: the zero command (peer-to-peer links outlive the master)."""
        self._ready = False
        with contextlib.suppress(Exception):  # a failing publish must not hide the fault being raised
            self._link.publish(command_message(np.zeros(len(self.config.pairs)), self.config))

    def _check_fault(self) -> None:
        if self._fault is not None:
            self._stop()
            raise BenchConnectionError(f"{self._fault}; the bench was sent the zero command and stopped")

    def _call_reset(self) -> tuple[bool, str]:
        """The reset service's answer, waited for at most ``reset_timeout_s``."""
        try:
            answer = self._link.call_reset(self.config.reset_timeout_s)
        except Exception as error:
            self._stop()
            raise BenchConnectionError(f"the tension reset service failed: {error}") from error
        self._check_fault()
        if answer is None:
            self._stop()
            raise BenchTimeoutError(f"the tension reset took longer than {self.config.reset_timeout_s} s")
        return bool(answer.success), str(answer.message)

    def _wait_pose(self, after: int, timeout_s: float, what: str) -> tuple[float, np.ndarray | None]:
        """The newest tracker reading once one newer than number ``after`` has arrived."""
        if self._pose_source is not None:
            try:
                stamp, skipped, position = self._pose_source.next_sample(timeout_s)
            except BenchTimeoutError:
                self._stop()
                raise
            self.skipped_readings += skipped
            self.deadline_misses += int(skipped > 0)
            return stamp, position
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while self._pose_count <= after:
                remaining = deadline - time.monotonic()
                if self._fault is not None or remaining <= 0:
                    break
                self._arrived.wait(min(remaining, 0.05))
            if self._fault is None and self._pose_count > after:
                self.skipped_readings += self._pose_count - after - 1
                self._answered = self._pose_count
                return self._pose
        self._check_fault()
        self._stop()
        raise BenchTimeoutError(
            f"no {what} on {self.config.topics['tip_pose']} for {timeout_s} s: the tracker is silent; "
            "the bench was sent the zero command and stopped"
        )

    def _read(self, after: int, sent: np.ndarray, clipped: bool) -> Reading:
        stamp, position = self._wait_pose(after, self.config.watchdog_s, "tracker reading")
        with self._arrived:
            self._arrived.wait_for(lambda: self._tendons[0] >= stamp, 1.0 / self.config.rate_hz)
            _, arrival, displacement, tension = self._tendons
        if time.monotonic() - arrival > self.config.watchdog_s:
            self._stop()
            raise BenchTimeoutError(
                f"no message on {self.config.topics['tendon_state']} for {self.config.watchdog_s} s: "
                "the load cells are silent; the bench was sent the zero command and stopped"
            )
        return Reading(
            time_s=stamp - self._origin_s,
            position_mm=position,
            tendon_displacement_mm=displacement,
            tendon_tension_n=tension,
            command_mm=np.asarray(sent, dtype=float).copy(),
            clipped=clipped,
        )
