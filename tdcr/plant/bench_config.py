"""Typed configuration of the real bench over ROS 1 or ROS 2, and the one table of its topics.

The bench of the thesis (§3.2): four DC motors with encoders and four load cells on a
microcontroller that talks ROS to the laptop, and an NDI electromagnetic tracker (40 Hz).
``ros`` picks ROS 1 (rospy and a master, the default) or ROS 2 (rclpy, DDS discovery in a
domain); both speak the same names and types. Every name below sits under
:attr:`BenchConfig.namespace` (default ``/tdcr``):

==================  ===========================  ==========  ==========================================
name                type                         direction   content
==================  ===========================  ==========  ==========================================
``command``         std_msgs/Float64MultiArray   tdcr → MCU  one displacement per tendon (mm), in the
                                                             order of ``tendons``: each motor's pair
                                                             pulled and released by as much (the
                                                             endoscope: A, B, -B, -A for motors A, B);
                                                             one per tracker reading
``tendon_state``    sensor_msgs/JointState       MCU → tdcr  name per tendon; position = encoder displacement
                                                             (m, + = pulled); effort = load cell (N)
``tip_pose``        geometry_msgs/PoseStamped    tracker →   tip position in the plant frame (m); an
                                                 tdcr        invalid sample has NaN coordinates
``reset_tension``   std_srvs/Trigger             tdcr → MCU  tension-controlled reset to neutral; answers
                    (service)                                when done (success false: the reset failed)
==================  ===========================  ==========  ==========================================

Over ROS 2 the sensor streams (``tendon_state``, ``tip_pose``) are read best-effort with a queue
of one (the newest reading is the only one worth having) and the command is sent reliable,
queue of one: a compatible match for a bench that publishes either way.

``tip_pose`` is not used when ``pose_source="ndi"``: tdcr then reads the tracker itself
through scikit-surgerynditracker (:mod:`tdcr.plant.ndi`).

Which motor drives which tendons is the config's ``pairs``: each entry ``[pulled, released]``
is one motor, named after the tendon it pulls; ``tendons`` is the order of the tendon arrays
on the wire. The thesis's endoscope is ``pairs = [["A", "D"], ["B", "C"]]``, ``tendons =
["A", "B", "C", "D"]``; a two-section robot lists four pairs and eight tendons.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from tdcr.errors import is_finite_number, refuse_unknown_keys
from tdcr.plant.config import TRACKER_RATE_HZ, ConfigError
from tdcr.plant.interface import Channel, Channels, PlantError


class BenchTimeoutError(PlantError):
    """The tracker, the load cells or the bench went silent (the watchdog fired)."""


class BenchConnectionError(PlantError):
    """The ROS master or the bench cannot be reached, or stopped answering."""


ROS_VERSIONS = (1, 2)
"""The ROS versions the bench speaks."""
DOMAIN_IDS = range(233)
"""ROS 2 domain ids valid on Linux (DDS's port arithmetic ends at 232)."""


TOPICS = {
    "command": "command",
    "tendon_state": "tendon_state",
    "tip_pose": "tip_pose",
    "reset_tension": "reset_tension",
}
"""Relative names of the bench's topics and service (see the module's table)."""


def topic_names(namespace: str) -> dict[str, str]:
    """Absolute topic and service names under ``namespace``."""
    base = "/" + namespace.strip("/")
    return {key: f"{base}/{name}".replace("//", "/") for key, name in TOPICS.items()}


_POSITIVE = (
    "rate_hz",
    "tendon_limit_mm",
    "tension_limit_n",
    "connect_timeout_s",
    "watchdog_s",
    "master_check_s",
    "reset_timeout_s",
)


@dataclass(frozen=True)
class BenchConfig:
    """How tdcr reaches the bench. Times in s, lengths in mm; JSON: ``{"kind": "bench", ...}``."""

    seed: int = 0
    """Seed of the excitation signals and agents run on the bench (the bench has no generator)."""
    ros: int = 1
    """ROS version of the bench: 1 (rospy, a ROS master) or 2 (rclpy, a DDS domain)."""
    master_uri: str | None = None
    """ROS 1: the master, e.g. ``http://127.0.0.1:11311``; None: the ``ROS_MASTER_URI`` environment
    variable."""
    domain_id: int | None = None
    """ROS 2: the DDS domain (0-232) of the bench; None: the ``ROS_DOMAIN_ID`` environment variable,
    else 0. Discovery range (``ROS_AUTOMATIC_DISCOVERY_RANGE``) comes from the environment."""
    namespace: str = "/tdcr"
    """Namespace of the topics and the service (module table)."""
    node_name: str = "tdcr_bench"
    """Name of tdcr's ROS node (ROS 1: one per process)."""
    rate_hz: float = TRACKER_RATE_HZ
    """Tracker rate (Hz); the plant acts once per reading."""
    tendon_limit_mm: float = 8.0
    """Largest displacement command per tendon pair, both directions (mm)."""
    tendons: tuple[str, ...] = ("A", "B", "C", "D")
    """The tendons, in the order of the ``command`` and ``tendon_state`` arrays."""
    pairs: tuple[tuple[str, str], ...] = (("A", "D"), ("B", "C"))
    """One ``(pulled, released)`` pair of tendons per motor; the motor is named after the
    tendon it pulls, and its command displaces that tendon by +u and the other by -u."""
    tension_limit_n: float = 10.0
    """Tendon tension that the safety layer treats as a fault (N)."""
    workspace_mm: dict[str, tuple[float, float]] | None = None
    """Tip range per axis at ±limit, {"x": [min, max], ...} (mm), measured on the bench;
    None: the default twin's (measure yours before training: the env normalises with it)."""
    pose_source: str = "topic"
    """``topic``: tip pose from ``tip_pose``; ``ndi``: read from the NDI tracker directly."""
    ndi: dict[str, Any] = field(default_factory=dict)
    """scikit-surgerynditracker configuration (``tracker type``, ``romfiles``, ``serial port``...)."""
    ndi_tool: int = 0
    """Index of the tip's tool among the tracker's tools."""
    registration: tuple[tuple[float, ...], ...] | None = None
    """4×4 homogeneous transform tracker frame → plant frame (mm); None: identity."""
    max_tracking_error_mm: float | None = None
    """NDI only: a sample whose tracking quality (RMS error, mm) exceeds this is invalid."""
    connect_timeout_s: float = 10.0
    """Time to wait for the master, subscribers, the service and first messages at start."""
    watchdog_s: float = 0.5
    """No tracker reading or tendon state for this long: the bench is stopped (zero command)."""
    master_check_s: float = 0.5
    """ROS 1: interval at which the master is checked; a dead master stops the bench."""
    reset_timeout_s: float = 30.0
    """Longest a tension reset may take."""

    def __post_init__(self) -> None:
        for name in _POSITIVE:
            value = getattr(self, name)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and value > 0):
                raise ConfigError(f"bench config: {name} must be a finite number > 0. Got {value!r}")
        self._check_ros()
        if self.pose_source not in ("topic", "ndi"):
            raise ConfigError(f"bench config: pose_source must be 'topic' or 'ndi'. Got {self.pose_source!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ConfigError(f"bench config: seed must be an integer >= 0. Got {self.seed!r}")
        if self.registration is not None and (
            len(self.registration) != 4 or any(len(row) != 4 for row in self.registration)
        ):
            raise ConfigError("bench config: registration must be a 4×4 matrix (list of 4 rows of 4 numbers)")
        if self.registration is not None and not np.all(np.isfinite(self.registration)):
            raise ConfigError("bench config: registration must hold finite numbers")
        _check_pairs(self.tendons, self.pairs)
        if self.workspace_mm is not None:
            bounds = self.workspace_mm
            shaped = isinstance(bounds, dict) and set(bounds) == set("xyz")
            shaped = shaped and all(
                len(b) == 2 and all(is_finite_number(v) for v in b) and b[0] < b[1] for b in bounds.values()
            )
            if not shaped:
                raise ConfigError(
                    "bench config: workspace_mm must map x, y and z each to [min, max], finite numbers "
                    f"with min < max. Got {bounds!r}"
                )

    def _check_ros(self) -> None:
        """``ros`` is 1 or 2, and only that version's connection field is set."""
        if type(self.ros) is not int or self.ros not in ROS_VERSIONS:
            raise ConfigError(f"bench config: ros must be 1 or 2 (the ROS version). Got {self.ros!r}")
        if self.domain_id is not None and (
            type(self.domain_id) is not int or self.domain_id not in DOMAIN_IDS
        ):
            raise ConfigError(
                f"bench config: domain_id must be an integer from 0 to 232, or null. Got {self.domain_id!r}"
            )
        if self.ros == 1 and self.domain_id is not None:
            raise ConfigError("bench config: domain_id is ROS 2's; a ROS 1 bench (ros: 1) has a master_uri")
        if self.ros == 2 and self.master_uri is not None:
            raise ConfigError("bench config: master_uri is ROS 1's; a ROS 2 bench (ros: 2) has a domain_id")

    @property
    def channels(self) -> Channels:
        """The bench's motors (one per pair), its tendons and the tracked tip x, y, z (mm)."""
        return Channels(
            commands=tuple(Channel(pulled, "mm") for pulled, _ in self.pairs),
            tendons=self.tendons,
            outputs=tuple(Channel(axis, "mm", "tip") for axis in "xyz"),
        )

    def tendon_displacements(self, command_mm: np.ndarray) -> np.ndarray:
        """Each tendon's displacement (mm, in ``tendons`` order) for one command per motor."""
        index = {name: i for i, name in enumerate(self.tendons)}
        displacement = np.zeros(len(self.tendons))
        for value, (pulled, released) in zip(np.asarray(command_mm, dtype=float), self.pairs, strict=True):
            displacement[index[pulled]] = value
            displacement[index[released]] = -value
        return displacement

    @property
    def topics(self) -> dict[str, str]:
        """Absolute names of this bench's topics and service."""
        return topic_names(self.namespace)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form, with ``"kind": "bench"`` so that it loads back as a bench."""
        return {"kind": "bench", **json.loads(json.dumps(dataclasses.asdict(self)))}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "bench config") -> BenchConfig:
        """Build from a mapping (``kind`` may be present); unknown keys are an error naming them."""
        values = {key: value for key, value in data.items() if key != "kind"}
        refuse_unknown_keys(values, (f.name for f in fields(cls)), f"{source}: unknown key(s)", ConfigError)
        if values.get("workspace_mm") is not None:
            values["workspace_mm"] = {axis: tuple(bounds) for axis, bounds in values["workspace_mm"].items()}
        if values.get("registration") is not None:
            values["registration"] = tuple(tuple(float(v) for v in row) for row in values["registration"])
        if isinstance(values.get("tendons"), list):
            values["tendons"] = tuple(values["tendons"])
        if isinstance(values.get("pairs"), list):
            values["pairs"] = tuple(
                tuple(pair) if isinstance(pair, list) else pair for pair in values["pairs"]
            )
        return cls(**values)

    def save(self, path: Path) -> None:
        """Write the resolved config as JSON (atomically)."""
        from tdcr.io import write_text_atomic

        write_text_atomic(Path(path), json.dumps(self.to_dict(), indent=2) + "\n")


def _check_pairs(tendons: object, pairs: object) -> None:
    """Every tendon named once and driven by exactly one motor, as (pulled, released) pairs."""
    names = list(tendons) if isinstance(tendons, tuple) else None
    if (
        not names
        or not all(isinstance(n, str) and n.isidentifier() for n in names)
        or len(set(names)) != len(names)
    ):
        raise ConfigError(
            f"bench config: tendons must be distinct names (letters, digits, _). Got {tendons!r}"
        )
    shaped = isinstance(pairs, tuple) and pairs and all(isinstance(p, tuple) and len(p) == 2 for p in pairs)
    driven = [name for pair in pairs for name in pair] if shaped else []
    if not shaped or sorted(driven) != sorted(names):
        raise ConfigError(
            "bench config: pairs must list [pulled, released] tendons per motor, each tendon in exactly one "
            f"pair. Got pairs {pairs!r} for tendons {list(names)}"
        )
