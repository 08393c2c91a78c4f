"""Stage 3, model-based control: receding-horizon control on the identified NARX model.

It sits after :mod:`tdcr.experts` (it uses the model and its simulators, no gymnasium);
the environments and the learners use it as a policy (observation → action), and the
environments lay their observations out by its :class:`FrameLayout` (which MPC reads back).

May import: plant, sysid, experts.
"""

from tdcr.control.config import MpcConfig, MpcStats
from tdcr.control.frames import FrameLayout, WidthError
from tdcr.control.mpc import MpcController

__all__ = ["FrameLayout", "MpcConfig", "MpcController", "MpcStats", "WidthError"]
