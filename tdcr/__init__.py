"""tdcr: from no model to a learned closed-loop controller for a tendon-driven continuum robot.

``import tdcr`` registers the Gymnasium id :data:`ENV_ID` (built by
:func:`tdcr.envs.registration.make_reach`, imported only when an env is made).
"""

__version__ = "0.1.0"

ENV_ID = "tdcr/Reach-v0"
"""The reaching env: ``gymnasium.make(ENV_ID, backend="model", model="model.npz", task="global")``."""


def _register_envs() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # the plant stage works without Gymnasium
        return
    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point="tdcr.envs.registration:make_reach")


_register_envs()
