"""The bench's topics and service over ROS 1 (rospy and a real master).

Two links, each the ROS-specific part of one side, so that the synchronisation, watchdog and
deadline accounting (:mod:`tdcr.plant.bench`) and the twin node's loop
(:mod:`tdcr.plant.bench_twin`) are written once for both ROS versions:

- :class:`Ros1Link`, tdcr's side: publishes the command, hands each ``tendon_state`` and
  ``tip_pose`` message to the plant, calls ``reset_tension``, and checks the master every
  ``master_check_s`` (topics keep flowing peer to peer without it, so this is checked
  explicitly; a dead master is a fault).
- :class:`Ros1NodeLink`, the bench's side, for the served twin.

rospy allows one node per process: every link of a process shares it.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any

from tdcr.plant.bench_config import BenchConfig, BenchConnectionError, topic_names
from tdcr.plant.bench_wire import use_ros, wait_for_subscriber

_FLUSH_S = 0.1
"""Time given to rospy's sending thread before the node goes away."""


def start_ros_node(name: str, master_uri: str | None) -> str:
    """Start this process's ROS node (once; later calls reuse it); returns the master URI."""
    use_ros(1)
    import rosgraph
    import rospy

    uri = master_uri or os.environ.get("ROS_MASTER_URI")
    if not uri:
        raise BenchConnectionError("no ROS master given: set the bench config's master_uri or ROS_MASTER_URI")
    if not rosgraph.is_master_online(uri):
        raise BenchConnectionError(f"no ROS master answers at {uri}: start roscore there, or fix the URI")
    if rospy.core.is_initialized():
        running = rosgraph.get_master_uri()
        if running.rstrip("/") != uri.rstrip("/"):
            raise BenchConnectionError(f"this process's ROS node uses the master {running}, not {uri}")
        return uri
    os.environ["ROS_MASTER_URI"] = uri
    rospy.init_node(name, disable_signals=True)
    return uri


class Ros1Link:
    """tdcr's side of the bench over ROS 1 (see the module docstring).

    Args:
        config: the bench config (master, namespace, node name).
        on_tendons: called with each ``tendon_state`` message.
        on_pose: called with each ``tip_pose`` message; None: the topic is not read.
        on_fault: called with a sentence when the master stops answering.
    """

    def __init__(
        self,
        config: BenchConfig,
        on_tendons: Callable[[Any], None],
        on_pose: Callable[[Any], None] | None,
        on_fault: Callable[[str], None],
    ) -> None:
        self._uri = start_ros_node(config.node_name, config.master_uri)
        import rospy
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger

        self.config = config
        self._on_fault = on_fault
        self._master_lost = False
        self._closed = threading.Event()
        topics = config.topics
        self._publisher = rospy.Publisher(topics["command"], Float64MultiArray, queue_size=1)
        self._subscribers = [rospy.Subscriber(topics["tendon_state"], JointState, on_tendons)]
        if on_pose is not None:
            self._subscribers.append(rospy.Subscriber(topics["tip_pose"], PoseStamped, on_pose))
        self._reset_service = rospy.ServiceProxy(topics["reset_tension"], Trigger)

    def wait_for_bench(self, deadline: float) -> None:
        """Wait for a subscriber of the command and the reset service, then watch the master."""
        import rospy

        topics, timeout = self.config.topics, self.config.connect_timeout_s
        nobody = f"nothing subscribes to {topics['command']} after {timeout} s: is the bench node running?"
        wait_for_subscriber(self._publisher.get_num_connections, deadline, nobody)
        try:
            rospy.wait_for_service(topics["reset_tension"], timeout=max(0.1, deadline - time.monotonic()))
        except rospy.ROSException as error:
            service = topics["reset_tension"]
            raise BenchConnectionError(f"the service {service} is not offered: {error}") from error
        threading.Thread(target=self._watch_master, name="tdcr-master-watch", daemon=True).start()

    def publish(self, message: Any) -> None:
        """Send one ``command`` message."""
        self._publisher.publish(message)

    def call_reset(self, timeout_s: float) -> Any:
        """The reset service's answer within ``timeout_s`` (None: none came; rospy has no timeout,
        so the call runs in a thread); an exception the call raised is re-raised here."""
        answer: list[Any] = []

        def call() -> None:
            try:
                answer.append(self._reset_service())
            except Exception as error:  # re-raised below, in the caller's thread
                answer.append(error)

        worker = threading.Thread(target=call, name="tdcr-reset", daemon=True)
        worker.start()
        worker.join(timeout_s)
        if answer and isinstance(answer[0], Exception):
            raise answer[0]
        return answer[0] if answer else None

    def close(self) -> None:
        """Let the last message go out; unregister from the master (when it still answers)."""
        self._closed.set()
        time.sleep(_FLUSH_S)  # rospy sends from a thread of its own
        if self._master_lost:
            return
        for subscriber in self._subscribers:
            subscriber.unregister()
        self._publisher.unregister()

    def _watch_master(self) -> None:
        import rosgraph

        while not self._closed.wait(self.config.master_check_s):
            if not rosgraph.is_master_online(self._uri):
                self._master_lost = True
                self._on_fault(f"the ROS master at {self._uri} stopped answering")
                return


class Ros1NodeLink:
    """The bench's side over ROS 1: the topics and the service of a bench node.

    Args:
        namespace: of the topics and the service.
        master_uri: the master; None: ``ROS_MASTER_URI``.
        on_command: called with each ``command`` message.
        on_reset: runs a tension reset; returns (success, message).
    """

    def __init__(
        self,
        namespace: str,
        master_uri: str | None,
        on_command: Callable[[Any], None],
        on_reset: Callable[[], tuple[bool, str]],
    ) -> None:
        start_ros_node("tdcr_twin_bench", master_uri)
        import rospy
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger, TriggerResponse

        def reset(request: Any) -> Any:
            return TriggerResponse(*on_reset())

        topics = topic_names(namespace)
        self._tendon_publisher = rospy.Publisher(topics["tendon_state"], JointState, queue_size=10)
        self._pose_publisher = rospy.Publisher(topics["tip_pose"], PoseStamped, queue_size=10)
        self._subscriber = rospy.Subscriber(topics["command"], Float64MultiArray, on_command)
        self._service = rospy.Service(topics["reset_tension"], Trigger, reset)

    def now(self) -> Any:
        """The stamp for a message published now."""
        import rospy

        return rospy.Time.now()

    def running(self) -> bool:
        """False once ROS shuts down."""
        import rospy

        return not rospy.is_shutdown()

    def warn(self, text: str) -> None:
        import rospy

        rospy.logwarn(text)

    def publish(self, tendons: Any, pose: Any) -> None:
        """One period's ``tendon_state`` and then ``tip_pose``."""
        self._tendon_publisher.publish(tendons)
        self._pose_publisher.publish(pose)

    def close(self) -> None:
        """Withdraw the topics and the service."""
        self._service.shutdown()
        self._subscriber.unregister()
        self._tendon_publisher.unregister()
        self._pose_publisher.unregister()
