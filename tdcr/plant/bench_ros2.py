"""The bench's topics and service over ROS 2 (rclpy, DDS discovery in a domain).

The ROS 2 counterparts of :mod:`tdcr.plant.bench_ros1`'s links, with the same methods, so
that :class:`tdcr.plant.bench.BenchPlant` and the twin node's loop run unchanged on either:

- :class:`Ros2Link`, tdcr's side: publishes the command, hands each ``tendon_state`` and
  ``tip_pose`` message to the plant, calls ``reset_tension``.
- :class:`Ros2NodeLink`, the bench's side, for the served twin.

Each link is one :class:`Ros2Session`: its own rclpy context in the bench config's domain
(``domain_id``, else ``ROS_DOMAIN_ID``), one node and one executor thread that runs every
callback (the plant's callbacks only store the newest reading and wake the waiting step).
QoS is explicit (:func:`sensor_qos`, :func:`command_qos`). ROS 2 has no master to lose: a
bench that goes away is found by the plant's watchdog, as a silent tracker.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tdcr.plant.bench_config import BenchConfig, BenchConnectionError, topic_names
from tdcr.plant.bench_wire import use_ros, wait_for_subscriber

FLUSH_S = 0.5
"""Longest wait for the bench to acknowledge the last (zero) command before the node goes away."""


def _qos(reliable: bool) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=reliability,
        durability=DurabilityPolicy.VOLATILE,
    )


def sensor_qos() -> Any:
    """``tendon_state`` and ``tip_pose``: best-effort, the newest sample only (depth 1); a
    best-effort reader matches a bench that publishes reliable or best-effort."""
    return _qos(reliable=False)


def command_qos() -> Any:
    """``command``: reliable, depth 1 (a lost command would hold the last one for a period)."""
    return _qos(reliable=True)


class Ros2Session:
    """One rclpy context (in ``domain_id``; None: ``ROS_DOMAIN_ID``), one node, one executor
    thread. ``on_error`` hears of a callback that raised (which stops the executor)."""

    def __init__(self, node_name: str, domain_id: int | None, on_error: Callable[[str], None]) -> None:
        use_ros(2)
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        try:
            rclpy.init(
                context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO
            )
            self.node = rclpy.create_node(node_name, context=self.context)
        except Exception as error:  # rclpy's RCLError, InvalidNodeNameException ...: say which
            self.context.try_shutdown()
            raise BenchConnectionError(f"ROS 2 could not start node {node_name!r}: {error}") from error
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._on_error = on_error
        self._thread = threading.Thread(target=self._spin, name=f"tdcr-ros2-{node_name}", daemon=True)

    def start(self) -> None:
        """Start the executor thread (after the node's topics and services are made)."""
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass
        except Exception as error:  # a callback raised: nothing is read any more
            self._on_error(f"the ROS 2 executor stopped: {error!r}")

    def close(self) -> None:
        """Stop the executor, destroy the node, shut the context down."""
        self.executor.shutdown(timeout_sec=1.0)
        if self._thread.ident is not None:  # started
            self._thread.join(timeout=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    @contextlib.contextmanager
    def closed_on_failure(self) -> Iterator[None]:
        """Close the session when making its node's topics and services fails, so a failed
        link leaves no node or context behind."""
        try:
            yield
        except BaseException:
            self.close()
            raise


class Ros2Link:
    """tdcr's side of the bench over ROS 2 (see the module docstring); the arguments are
    :class:`tdcr.plant.bench_ros1.Ros1Link`'s (``on_fault`` hears of a failed executor)."""

    def __init__(
        self,
        config: BenchConfig,
        on_tendons: Callable[[Any], None],
        on_pose: Callable[[Any], None] | None,
        on_fault: Callable[[str], None],
    ) -> None:
        self.config = config
        self._session = Ros2Session(config.node_name, config.domain_id, on_fault)
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger

        node, topics = self._session.node, config.topics
        with self._session.closed_on_failure():
            self._publisher = node.create_publisher(Float64MultiArray, topics["command"], command_qos())
            node.create_subscription(JointState, topics["tendon_state"], on_tendons, sensor_qos())
            if on_pose is not None:
                node.create_subscription(PoseStamped, topics["tip_pose"], on_pose, sensor_qos())
            self._client = node.create_client(Trigger, topics["reset_tension"])
            self._request = Trigger.Request
            self._session.start()

    def wait_for_bench(self, deadline: float) -> None:
        """Wait for a subscriber of the command and the reset service (DDS discovery)."""
        import time

        topics, timeout = self.config.topics, self.config.connect_timeout_s
        nobody = (
            f"nothing subscribes to {topics['command']} after {timeout} s in ROS 2 domain "
            f"{self._session.context.get_domain_id()}: is the bench node running?"
        )
        wait_for_subscriber(self._publisher.get_subscription_count, deadline, nobody)
        if not self._client.wait_for_service(timeout_sec=max(0.1, deadline - time.monotonic())):
            raise BenchConnectionError(
                f"the service {topics['reset_tension']} is not offered after {timeout} s"
            )

    def publish(self, message: Any) -> None:
        """Send one ``command`` message."""
        self._publisher.publish(message)

    def call_reset(self, timeout_s: float) -> Any:
        """The reset service's answer within ``timeout_s`` (None: none came); an exception the
        call ended with is raised here."""
        future = self._client.call_async(self._request())
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            self._client.remove_pending_request(future)
            return None
        if future.exception() is not None:
            raise future.exception()
        return future.result()

    def close(self) -> None:
        """Wait (at most :data:`FLUSH_S`) for the bench to acknowledge the last command, then go."""
        from rclpy.duration import Duration

        self._publisher.wait_for_all_acked(Duration(seconds=FLUSH_S))
        self._session.close()


class Ros2NodeLink:
    """The bench's side over ROS 2: the topics and the service of a bench node; the arguments
    are :class:`tdcr.plant.bench_ros1.Ros1NodeLink`'s, with the domain for the master."""

    def __init__(
        self,
        namespace: str,
        domain_id: int | None,
        on_command: Callable[[Any], None],
        on_reset: Callable[[], tuple[bool, str]],
    ) -> None:
        self._session = Ros2Session("tdcr_twin_bench", domain_id, self.warn)
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger

        def reset(request: Any, response: Any) -> Any:
            response.success, response.message = on_reset()
            return response

        node, topics = self._session.node, topic_names(namespace)
        self._node = node
        with self._session.closed_on_failure():
            self._tendon_publisher = node.create_publisher(JointState, topics["tendon_state"], sensor_qos())
            self._pose_publisher = node.create_publisher(PoseStamped, topics["tip_pose"], sensor_qos())
            node.create_subscription(Float64MultiArray, topics["command"], on_command, command_qos())
            node.create_service(Trigger, topics["reset_tension"], reset)
            self._session.start()

    def now(self) -> Any:
        """The stamp for a message published now."""
        return self._node.get_clock().now().to_msg()

    def running(self) -> bool:
        """False once the context is shut down."""
        return self._session.context.ok()

    def warn(self, text: str) -> None:
        self._node.get_logger().warning(text)

    def publish(self, tendons: Any, pose: Any) -> None:
        """One period's ``tendon_state`` and then ``tip_pose``."""
        self._tendon_publisher.publish(tendons)
        self._pose_publisher.publish(pose)

    def close(self) -> None:
        """Withdraw the topics and the service (the node and its context go)."""
        self._session.close()


@contextlib.contextmanager
def claimed_domain(ids: range = range(1, 101)) -> Iterator[int]:
    """A ROS 2 domain id (of ``ids``; 0, everyone's default, is left out) that no other process
    on this machine holds while the block runs: a lock file per id in the temporary folder.
    Rehearsals, tests and benchmarks that run side by side then never see each other's topics."""
    import fcntl
    import tempfile

    start = os.getpid() % len(ids)
    for domain in (*ids[start:], *ids[:start]):
        handle = (Path(tempfile.gettempdir()) / f"tdcr-ros2-domain-{domain}.lock").open("a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            handle.close()
        return
    raise BenchConnectionError(f"every ROS 2 domain id from {ids.start} to {ids.stop - 1} is in use here")
