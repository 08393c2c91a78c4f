"""An MPC controller as a file, so that it can be named wherever a policy file is: the
residual guide of a SAC run or a study arm (SAC then learns a correction on top of MPC),
``tdcr evaluate``, a residual agent's deployed policy.

The file is JSON: the NARX model's path and SHA-256 (a model retrained under the same name is
refused, not silently used), the model's channels (the widths of the observations it reads),
the :class:`~tdcr.control.MpcConfig` (with the action delay of the backend it was made for)
and the workspace (per output name) and tendon limit that the observations are normalised
in. Everything a controller needs is in the file; nothing is taken from the run that loads
it, which instead checks that the two agree (:func:`check_controller_fits`). A file written
before the channels were recorded is read as the endoscope's (2 commands, x, y, z) if its
model has those widths, and refused otherwise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdcr.control.config import MpcConfig
from tdcr.control.frames import FrameLayout, WidthError, check_widths
from tdcr.control.mpc import MpcController
from tdcr.errors import TdcrError, is_finite_number, refuse_unknown_keys
from tdcr.io import file_digest, load_json_object, write_json_atomic
from tdcr.plant.coordinates import Workspace
from tdcr.plant.interface import Channels, endoscope_channels
from tdcr.sysid.narx import NarxModel

CONTROLLER_FORMAT = "tdcr-mpc-controller"
CONTROLLER_KEYS = ("format", "model", "model_sha256", "config", "workspace_mm", "tendon_limit_mm", "channels")
"""The entries of a controller file (``channels`` missing from files written before it)."""
EXPORT_AGAIN = "export it again (`tdcr mpc export`)"
CONTROLLER_SUFFIX = ".json"
"""Controller files are ``.json``; policy files (networks) are ``.pt``."""


def is_controller_file(path: str | Path) -> bool:
    """Does ``path`` name a controller file rather than a policy file?"""
    return Path(path).suffix == CONTROLLER_SUFFIX


def save_mpc_controller(path: Path, model_path: Path, controller: MpcController) -> Path:
    """Write ``controller`` (predicting with the model file ``model_path``) to ``path``."""
    if not is_controller_file(path):
        raise TdcrError(f"a controller file must end in {CONTROLLER_SUFFIX}. Got {path}")
    payload = {
        "format": CONTROLLER_FORMAT,
        "model": str(Path(model_path).resolve()),
        "model_sha256": file_digest(model_path),
        "config": controller.config.to_dict(),
        "workspace_mm": {
            name: [float(low), float(high)]
            for name, low, high in zip(
                controller.channels.output_names,
                controller.workspace.low_mm,
                controller.workspace.high_mm,
                strict=True,
            )
        },
        "tendon_limit_mm": controller.limit_mm,
        "channels": controller.channels.to_dict(),
    }
    write_json_atomic(Path(path), payload)
    return Path(path)


def load_mpc_controller(path: Path) -> MpcController:
    """The MPC controller a controller file describes, with a fresh state; a file that is not
    one, or has an entry of the wrong type or out of range, is refused naming it."""
    payload = load_json_object(path)
    if payload.get("format") != CONTROLLER_FORMAT:
        raise TdcrError(
            f"{path} is not a controller file (format {CONTROLLER_FORMAT!r}); "
            "write one with `tdcr mpc export`"
        )
    refuse_unknown_keys(payload, CONTROLLER_KEYS, f"{path}: unknown entries")
    missing = [key for key in CONTROLLER_KEYS if key not in payload and key != "channels"]
    if missing:
        raise TdcrError(f"{path}: controller file misses {missing}; {EXPORT_AGAIN}")
    model_path = Path(str(payload["model"]))
    if file_digest(model_path) != payload["model_sha256"]:
        raise TdcrError(
            f"controller file {path}: its model {model_path} is missing or has changed since "
            f"the controller was exported; {EXPORT_AGAIN}"
        )
    model = NarxModel.load(model_path)
    try:
        channels = recorded_channels(payload, model, path)
        config = dict(payload["config"])
        refuse_unknown_keys(config, MpcConfig.__dataclass_fields__, f"{path}: unknown MPC setting(s)")
        if config.get("tracking_weights") is not None:
            config["tracking_weights"] = tuple(config["tracking_weights"])
        mpc = MpcConfig(**config)
        bounds = np.array([payload["workspace_mm"][name] for name in channels.output_names], dtype=float)
        workspace = Workspace(bounds[:, 0], bounds[:, 1])
    except WidthError:
        raise
    except (TypeError, ValueError, AttributeError, KeyError, IndexError) as error:
        raise TdcrError(f"{path}: bad controller setting ({error}); {EXPORT_AGAIN}") from None
    limit = payload["tendon_limit_mm"]
    if not (is_finite_number(limit) and limit > 0):
        raise TdcrError(f"{path}: tendon_limit_mm must be a finite number > 0. Got {limit!r}")
    try:
        return MpcController(model, mpc, workspace=workspace, tendon_limit_mm=float(limit))
    except WidthError as error:  # settings of other widths than the model's
        raise WidthError(f"{path}: {error}; {EXPORT_AGAIN}") from None


def recorded_channels(payload: dict, model: NarxModel, path: Path) -> Channels:
    """The channels a controller file records, checked against its model's widths; for a file
    written before they were recorded, the endoscope's if the model has its widths."""
    if "channels" in payload:
        channels = Channels.from_dict(payload["channels"])
    elif FrameLayout.of(model.channels) == FrameLayout.of(endoscope_channels()):
        channels = endoscope_channels()
    else:
        raise WidthError(
            f"{path}: written before controller files recorded their widths, and its model is not the "
            f"endoscope's (2 commands, 3 outputs); {EXPORT_AGAIN}"
        )
    check_widths(channels, model.channels, f"controller file {path}", EXPORT_AGAIN)
    return channels


def check_controller_fits(controller: MpcController, backend, source: str) -> None:
    """Refuse a controller made for another backend than ``backend`` (an env backend: its
    ``channels``, ``workspace``, ``tendon_limit_mm`` and ``action_delay_steps``), whose
    observations it would decode in the wrong widths or coordinates or one frame off."""
    check_widths(
        controller.channels, backend.channels, f"controller {source}", "export one for this backend's model"
    )
    problems = []
    delay = controller.config.action_delay_steps
    if delay != backend.action_delay_steps:
        problems.append(f"action delay {delay} ≠ {backend.action_delay_steps} steps")
    if abs(controller.limit_mm - backend.tendon_limit_mm) > 1e-9:
        problems.append(f"tendon limit {controller.limit_mm} ≠ {backend.tendon_limit_mm} mm")
    if np.abs(controller.workspace.bounds_mm - backend.workspace.bounds_mm).max() > 1e-6:
        problems.append("its workspace differs")
    if problems:
        raise TdcrError(
            f"controller {source} was exported for another backend ({'; '.join(problems)}); "
            "export it for this one (`tdcr mpc export --backend ...`)"
        )
