"""Stage 3, model-based control: receding-horizon control on the identified NARX model.

It sits after :mod:`tdcr.experts` (it uses the model and its simulators, no gymnasium);
the environments and the learners use it as a policy (observation → action).

May import: plant, sysid, experts.
"""

from tdcr.control.config import MpcConfig, MpcStats
from tdcr.control.mpc import MpcController

__all__ = ["MpcConfig", "MpcController", "MpcStats"]
