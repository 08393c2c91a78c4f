"""Policy files: the weights of a SAC actor and what they expect, without pickle.

A policy file is a ``torch.save`` of a plain dict (tensors, strings, numbers, lists),
read back with ``torch.load(weights_only=True)``, so loading never runs code. It holds the
actor's ``state_dict`` (``latent_pi``, ``mu``, ``log_std``), the observation and action
sizes, the hidden layers, the channels of the env it was made for (its widths: commands,
outputs, goal; a policy is refused on an env of other widths) and free-form metadata (how it
was made). A file written before the channels were recorded is the endoscope's (2 commands,
3 outputs) if its sizes say so (2 actions, frames of 9), and fits no env otherwise.
:func:`load_controller` reads either a policy file or an MPC controller file
(:mod:`tdcr.control.controller_file`), whichever a path names: both deploy as
``observation → action``.

A warm start (:func:`warm_start`) copies these weights into a new SB3 SAC actor. That is
the thesis's method: the actor is initialised; the critics, their targets, the entropy
coefficient, the optimiser states and the replay buffer are not (they start as in a run
from scratch).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.vec_env import VecEnv

from tdcr.control import MpcController
from tdcr.control.controller_file import check_controller_fits, is_controller_file, load_mpc_controller
from tdcr.control.frames import FrameLayout, check_widths
from tdcr.envs.evaluation import Policy
from tdcr.errors import TdcrError, is_integer, refuse_unknown_keys
from tdcr.io import atomic_path, load_plain_torch
from tdcr.plant import Channels, endoscope_channels
from tdcr.policies.guides import residual_action

POLICY_FORMAT = "tdcr-policy"
POLICY_FORMAT_VERSION = 1
POLICY_KEYS = (
    "format",
    "format_version",
    "observation_size",
    "action_size",
    "net_arch",
    "state_dict",
    "metadata",
    "channels",
)
"""The entries of a policy file (``channels`` missing from files written before it)."""
REMEDY = "train, clone or export the policy again"


def mean_action(actor, observations: torch.Tensor) -> torch.Tensor:
    """The deterministic action (mean, tanh-squashed, as SAC deploys it) of a SAC actor or a
    policy file's network for a batch of flat observations (n, size); differentiable, so
    training code can backpropagate through it (wrap in ``torch.no_grad`` to deploy). The
    one definition of "what a policy does": behaviour cloning, the prior pull, analytic
    policy gradients and :class:`PolicyFile` all call it."""
    return torch.tanh(actor.mu(actor.latent_pi(observations.to(actor.mu.weight.dtype))))


class PolicyFileError(TdcrError):
    """A policy file is unreadable, of another version, or does not fit the environment."""


def env_channels(env) -> Channels:
    """The channels of a reach env (wrapped or not) or of a vectorised one (SB3's ``VecEnv``,
    the batched env): the widths a policy trained on it has."""
    if isinstance(env, VecEnv):
        return env.get_attr("channels", [0])[0]
    return env.get_wrapper_attr("channels")


def save_policy(
    path: Path,
    actor: torch.nn.Module,
    observation_size: int,
    action_size: int,
    net_arch: list[int],
    metadata: dict[str, Any] | None = None,
    channels: Channels | None = None,
) -> Path:
    """Write an actor's weights and shape, and the ``channels`` of the env it is for (None:
    unrecorded, as in files written before them), as a policy file (atomically)."""
    payload = {
        "format": POLICY_FORMAT,
        "format_version": POLICY_FORMAT_VERSION,
        "observation_size": int(observation_size),
        "action_size": int(action_size),
        "net_arch": [int(n) for n in net_arch],
        "state_dict": {name: tensor.detach().cpu().clone() for name, tensor in actor.state_dict().items()},
        "metadata": metadata or {},
    }
    if channels is not None:
        payload["channels"] = channels.to_dict()
    with atomic_path(Path(path)) as temporary:
        torch.save(payload, temporary)
    return Path(path)


def load_policy(path: Path) -> dict[str, Any]:
    """Read a policy file; errors name the file and the problem."""
    path = Path(path)
    try:
        payload = load_plain_torch(path, "policy file", REMEDY, PolicyFileError)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such policy file") from None
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise PolicyFileError(f"{path}: not a {POLICY_FORMAT} file")
    if payload.get("format_version") != POLICY_FORMAT_VERSION:
        raise PolicyFileError(
            f"{path}: policy format version {payload.get('format_version')!r}; this tdcr reads "
            f"{POLICY_FORMAT_VERSION}"
        )
    refuse_unknown_keys(payload, POLICY_KEYS, f"{path}: policy file has unknown entries", PolicyFileError)
    missing = [k for k in POLICY_KEYS if k not in payload and k != "channels"]
    if missing:
        raise PolicyFileError(f"{path}: policy file misses {missing}; {REMEDY}")
    check_policy_fields(path, payload)
    for name, tensor in payload["state_dict"].items():
        if not isinstance(tensor, torch.Tensor) or not bool(torch.isfinite(tensor).all()):
            raise PolicyFileError(
                f"{path}: weight {name!r} is not a finite tensor (a diverged or corrupt policy)"
            )
    return payload


def check_policy_fields(path: Path, payload: dict[str, Any]) -> None:
    """Refuse entries of the wrong type: sizes that are not positive integers, layers that
    are not a list of them, a ``state_dict`` or ``metadata`` that is not a dict."""
    layers = payload["net_arch"] if isinstance(payload["net_arch"], list) else [payload["net_arch"], None]
    sizes = [payload["observation_size"], payload["action_size"], *layers]
    if not all(is_integer(n) and n > 0 for n in sizes):
        raise PolicyFileError(
            f"{path}: observation_size, action_size and net_arch must be positive integers "
            f"(net_arch a list of them). Got {sizes!r}; {REMEDY}"
        )
    for name in ("state_dict", "metadata"):
        if not isinstance(payload[name], dict):
            raise PolicyFileError(f"{path}: {name} is a {type(payload[name]).__name__}, not a dict; {REMEDY}")
    if "channels" in payload:
        try:
            Channels.from_dict(payload["channels"])
        except ValueError as error:
            raise PolicyFileError(f"{path}: bad channels ({error}); {REMEDY}") from None


def policy_channels(payload: dict[str, Any]) -> Channels | None:
    """The channels a policy file was made for; for a file written before they were recorded,
    the endoscope's if its sizes are the endoscope's (2 actions, observations of 9-value
    frames), else None (it fits no env)."""
    if "channels" in payload:
        return Channels.from_dict(payload["channels"])
    endoscope = endoscope_channels()
    layout = FrameLayout.of(endoscope)
    sizes_fit = payload["action_size"] == layout.n_commands and payload["observation_size"] % layout.size == 0
    return endoscope if sizes_fit else None


def load_weights(
    module: torch.nn.Module, state: dict[str, torch.Tensor], path: Path, strict: bool = True, prefix: str = ""
):
    """``module.load_state_dict(state)``; a tensor of another shape than the module's is
    refused as a :class:`PolicyFileError` naming the file and the tensor (``prefix`` + name)."""
    expected = module.state_dict()
    for name, tensor in state.items():
        if name in expected and tuple(tensor.shape) != tuple(expected[name].shape):
            raise PolicyFileError(
                f"{path}: weight {prefix + name!r} has shape {list(tensor.shape)}, the network needs "
                f"{list(expected[name].shape)} (a corrupt or hand-edited file)"
            )
    return module.load_state_dict(state, strict=strict)


def check_fits(
    payload: dict[str, Any],
    observation_size: int,
    action_size: int,
    net_arch: list[int] | None,
    source: str,
    channels: Channels | None = None,
) -> None:
    """Refuse a policy made for another observation/action size or network (``net_arch``
    None: any network, e.g. a guide) or, given the env's ``channels``, for other widths
    (``payload["channels"]``: :func:`policy_channels`)."""
    if payload["observation_size"] != observation_size:
        raise PolicyFileError(
            f"{source}: policy expects observations of size {payload['observation_size']}, the environment "
            f"gives {observation_size}; train or clone a policy for this environment"
        )
    if payload["action_size"] != action_size:
        raise PolicyFileError(
            f"{source}: policy has {payload['action_size']} actions, the environment {action_size}"
        )
    if net_arch is not None and list(payload["net_arch"]) != list(net_arch):
        raise PolicyFileError(
            f"{source}: policy layers {payload['net_arch']} differ from the agent's {list(net_arch)}; "
            "set the same net_arch"
        )
    if channels is None:
        return
    made_for = payload["channels"]
    if made_for is None:
        raise PolicyFileError(
            f"{source}: policy file written before policies recorded their widths, and its sizes are not the "
            f"endoscope's; {REMEDY}"
        )
    check_widths(made_for, channels, f"policy {source}", "train or clone a policy for this environment")


def warm_start(model, path: Path) -> dict[str, Any]:
    """Load a policy file's weights into ``model.actor`` (SB3 SAC); returns its metadata."""
    payload = load_policy(path)
    observation_size = int(model.observation_space.shape[0])
    action_size = int(model.action_space.shape[0])
    check_fits(
        {**payload, "channels": policy_channels(payload)},
        observation_size,
        action_size,
        model.policy.net_arch["pi"] if isinstance(model.policy.net_arch, dict) else model.policy.net_arch,
        str(path),
        env_channels(model.get_env()),
    )
    missing, unexpected = load_weights(model.actor, payload["state_dict"], path, strict=False)
    if [m for m in missing if not m.startswith("features_extractor")] or unexpected:
        raise PolicyFileError(
            f"{path}: weights do not match the actor (missing {missing}, unexpected {unexpected})"
        )
    return payload["metadata"]


def save_actor_of(model, path: Path, metadata: dict[str, Any] | None = None) -> Path:
    """Save an SB3 SAC model's actor as a policy file, with the channels of its env."""
    net_arch = (
        model.policy.net_arch["pi"] if isinstance(model.policy.net_arch, dict) else model.policy.net_arch
    )
    return save_policy(
        path,
        model.actor,
        int(model.observation_space.shape[0]),
        int(model.action_space.shape[0]),
        list(net_arch),
        metadata,
        env_channels(model.get_env()),
    )


class PolicyFile:
    """A deterministic policy read from a policy file (no SB3 model needed)."""

    def __init__(self, path: Path) -> None:
        payload = load_policy(path)
        layers, size = [], payload["observation_size"]
        for width in payload["net_arch"]:
            layers += [torch.nn.Linear(size, width), torch.nn.ReLU()]
            size = width
        self.latent_pi = torch.nn.Sequential(*layers)
        self.mu = torch.nn.Linear(size, payload["action_size"])
        state = payload["state_dict"]
        for prefix, module in (("latent_pi.", self.latent_pi), ("mu.", self.mu)):
            own = {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}
            load_weights(module, own, path, prefix=prefix)
        self.observation_size = payload["observation_size"]
        self.action_size = payload["action_size"]
        self.net_arch = list(payload["net_arch"])
        self.channels = policy_channels(payload)
        """The channels (widths) of the env the policy was made for; None for an old file of
        sizes that are not the endoscope's (it fits no env)."""
        self.metadata = payload["metadata"]
        residual = self.metadata.get("residual_of")
        self.guide = load_controller(Path(residual["guide"])) if residual else None
        """A residual agent's base controller (policy or controller file named in the
        metadata), else None."""
        self.residual_scale = float(residual["scale"]) if residual else 0.0

    def mean_actions(self, observations: torch.Tensor) -> torch.Tensor:
        """The network's own mean actions (tanh-squashed, as SAC does; a residual agent's
        correction alone) for a batch of observations, without gradients."""
        with torch.no_grad():
            return mean_action(self, observations.reshape(-1, self.observation_size))

    def __call__(self, observation):
        """The deployed action for one observation: the mean action, or for a residual agent's
        file its guide's action plus the scaled correction (clipped)."""
        own = self.mean_actions(torch.as_tensor(observation, dtype=torch.float32)).numpy().reshape(-1)
        if self.guide is None:
            return own
        return residual_action(self.guide, self.residual_scale, observation, own)


def load_controller(path: Path) -> Policy:
    """A deployable controller read from a file: an MPC controller file (``.json``, written by
    ``tdcr mpc export``; stateful, so every call of this gives a fresh one) or a policy file."""
    if is_controller_file(path):
        return load_mpc_controller(path)
    return PolicyFile(path)


def file_payload(policy: PolicyFile) -> dict[str, Any]:
    """What :func:`check_fits` reads of a loaded policy file."""
    return {
        "observation_size": policy.observation_size,
        "action_size": policy.action_size,
        "net_arch": policy.net_arch,
        "channels": policy.channels,
    }


def check_policy_file(path: Path, env, net_arch: list[int] | None) -> None:
    """Read a policy file as a run will use it and refuse it, naming the file, if it is
    unreadable, has non-finite or ill-shaped weights, or does not fit the environment ``env``
    (its sizes and widths; and, unless ``net_arch`` is None, the agent's layers). Call it
    before a run creates anything."""
    check_fits(
        file_payload(PolicyFile(path)),
        int(env.observation_space.shape[0]),
        int(env.action_space.shape[0]),
        net_arch,
        str(path),
        env_channels(env),
    )


def check_controller(controller: Policy, env, source: str) -> None:
    """Refuse a controller (from :func:`load_controller`) that does not fit the reach env
    ``env``: a network for another observation or action size or other widths, or an MPC
    controller of other widths, that needs more frames than ``env`` stacks or was exported for
    another backend."""
    observation_size = int(env.observation_space.shape[0])
    if not isinstance(controller, MpcController):
        sizes = file_payload(controller)
        check_fits(sizes, observation_size, int(env.action_space.shape[0]), None, source, env_channels(env))
        return
    check_widths(
        controller.channels, env_channels(env), f"controller {source}", "export one for this environment"
    )
    frames = observation_size // controller.layout.size
    if controller.frames_needed() > frames:
        raise TdcrError(
            f"controller {source} needs {controller.frames_needed()} observed frames; "
            f"the environment stacks {frames}"
        )
    check_controller_fits(controller, env.unwrapped.backend, source)
