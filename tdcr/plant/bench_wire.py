"""The bench's messages as both ROS versions carry them, and which ROS a process speaks.

ROS 1 (rospy) and ROS 2 (rclpy) give the bench's message types the same Python names and
fields (``std_msgs.msg.Float64MultiArray``, ``sensor_msgs.msg.JointState``,
``geometry_msgs.msg.PoseStamped``, ``std_srvs.srv.Trigger``), so one function builds the
command and one reads a pose for both; only a header's stamp differs (``to_sec()`` in ROS 1,
``sec`` and ``nanosec`` in ROS 2).

The same names are why one process speaks one ROS: both ship top-level packages
``std_msgs``, ``sensor_msgs`` ... that cannot share a ``sys.path``. :func:`use_ros` puts the
chosen version's packages first (ROS 1's folder, e.g. ``.venv/ros-python`` or
``/opt/ros/noetic/...``, before or off the path) and refuses a process that already imported
the other's.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tdcr.plant.bench_config import BenchConfig, BenchConnectionError

MESSAGE_PACKAGES = ("std_msgs", "std_srvs", "geometry_msgs", "sensor_msgs", "rosgraph_msgs")
"""Top-level packages that ROS 1 and ROS 2 both ship under these names."""
CLIENT_LIBRARY = {1: "rospy", 2: "rclpy"}
"""The Python client library of each ROS version."""


def ros1_folder() -> str | None:
    """The ``sys.path`` entry that holds ROS 1's rospy (and its messages), or None."""
    for entry in sys.path:
        if entry and (Path(entry) / "rospy" / "__init__.py").is_file():
            return entry
    return None


def _speaks(module: Any, folder: str | None) -> int:
    """The ROS version of an imported message package: 1 if it was found in ROS 1's folder (the
    paths are compared as found, unresolved: the folder may hold symlinks to elsewhere)."""
    origin = Path(os.path.abspath(getattr(module, "__file__", None) or ""))
    return 1 if folder is not None and Path(os.path.abspath(folder)) in origin.parents else 2


def use_ros(version: int) -> None:
    """Make this process import ROS ``version``'s client library and message packages.

    Raises :class:`BenchConnectionError` when the process already imported the other version's
    messages (one process speaks one ROS) or when the client library is not installed.
    """
    folder = ros1_folder()
    loaded = {name: _speaks(sys.modules[name], folder) for name in MESSAGE_PACKAGES if name in sys.modules}
    other = sorted(name for name, speaks in loaded.items() if speaks != version)
    if other:
        raise BenchConnectionError(
            f"this process already uses ROS {3 - version}'s {', '.join(other)}: "
            f"one process speaks one ROS, run ROS {version} in another"
        )
    if folder is not None:
        sys.path.remove(folder)
        if version == 1:  # the folder holds only ROS modules, so it can come first
            sys.path.insert(0, folder)
        importlib.invalidate_caches()
    library = CLIENT_LIBRARY[version]
    try:
        importlib.import_module(library)
    except ImportError as error:
        setup = "make ros (scripts/ros-setup.sh)" if version == 1 else "make ros2 (the ros2 extra)"
        raise BenchConnectionError(
            f"ROS {version}'s {library} cannot be imported by this Python "
            f"({str(error).splitlines()[0]}); install it: {setup}"
        ) from error


def stamp_seconds(stamp: Any) -> float:
    """A header stamp in seconds: ROS 1's ``rospy.Time`` or ROS 2's ``builtin_interfaces/Time``."""
    if hasattr(stamp, "to_sec"):
        return float(stamp.to_sec())
    return stamp.sec + stamp.nanosec * 1e-9


def command_message(command_mm: np.ndarray, config: BenchConfig) -> Any:
    """The ``command`` message for one command per motor (mm): each tendon's displacement in
    the config's tendon order (the endoscope: [A, B, -B, -A])."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    message = Float64MultiArray()
    n = len(config.tendons)
    label = "tendon_displacement_mm_" + "".join(config.tendons)
    message.layout.dim = [MultiArrayDimension(label=label, size=n, stride=n)]
    message.data = [float(v) for v in config.tendon_displacements(command_mm)]
    return message


def pose_position_mm(message: Any) -> np.ndarray | None:
    """Tip position (mm) of a ``tip_pose`` message, or None for an invalid (non-finite) sample."""
    point = message.pose.position
    position = np.array([point.x, point.y, point.z], dtype=float) * 1000.0
    return position if np.all(np.isfinite(position)) else None


def wait_for_subscriber(subscribers: Callable[[], int], deadline: float, nobody: str) -> None:
    """Poll ``subscribers()`` (of the command topic) until the bench node subscribes; past
    ``deadline`` (``time.monotonic()``, the config's connect timeout) raise
    :class:`BenchConnectionError` with the message ``nobody``."""
    while subscribers() == 0:
        if time.monotonic() > deadline:
            raise BenchConnectionError(nobody)
        time.sleep(0.02)
