"""MPC on the evaluation protocol: the baseline every learned controller is held against.

:func:`evaluate_mpc` runs :class:`tdcr.control.MpcController` on the model or on the plant
(the twin, through the plant backend, so the safety layer sits in front) over the
12-goal step and skew-sine references of :mod:`tdcr.envs.evaluation`, with the same goals
the learned policies are evaluated on (``tdcr evaluate --task global``), and reports the
protocol's metrics with the compute per step; :func:`controllers_on_protocol` runs it beside
policy files (the student, the sim experts) on the model and on the twin.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from tdcr.control import MpcConfig, MpcController
from tdcr.control.controller_file import save_mpc_controller
from tdcr.control.frames import check_widths
from tdcr.io import write_bytes_atomic, write_json_atomic
from tdcr.policies.policy_file import PolicyFile
from tdcr.policies.protocol import REFERENCES, protocol_rollouts
from tdcr.policies.setup import RunSpec, make_backend
from tdcr.sysid.narx import NarxModel

BACKENDS = ("model", "plant")
CONTROLLER_FILE = "mpc_controller.json"
"""The name ``tdcr mpc export`` and the pipeline's ``mpc`` stage give the controller file."""


def controller_for(model: NarxModel, backend, config: MpcConfig) -> MpcController:
    """An MPC controller matched to ``backend``: its widths (refused if not the model's),
    workspace, tendon limit and action delay."""
    check_widths(
        model.channels, backend.channels, "the MPC model", "identify a model of this backend's robot"
    )
    config = replace(config, action_delay_steps=backend.action_delay_steps)
    return MpcController(model, config, workspace=backend.workspace, tendon_limit_mm=backend.tendon_limit_mm)


def export_mpc(
    model_path: Path, config: MpcConfig, path: Path, backend: str = "plant", twin_config: dict | None = None
) -> Path:
    """Write MPC on ``model_path`` as a controller file matched to ``backend`` (its workspace,
    tendon limit and action delay; the plant: the twin of ``twin_config``), for use as a
    residual guide or wherever a policy file is read (:func:`tdcr.policies.policy_file.load_controller`)."""
    spec = RunSpec(backend=backend, model_path=str(model_path), twin_config=twin_config or {})
    controller = controller_for(NarxModel.load(Path(model_path)), make_backend(spec), config)
    return save_mpc_controller(Path(path), Path(model_path), controller)


def stem_of(prefix: str, backend: str) -> Callable[[str], str]:
    """File names of a controller's protocol runs: ``<prefix>_<backend>_<reference>``."""
    return lambda reference: f"{prefix}_{backend}_{reference}"


def evaluate_mpc(
    model_path: Path,
    config: MpcConfig,
    backend: str = "model",
    twin_config: dict | None = None,
    out: Path | None = None,
    realtime: bool = False,
    references: tuple[str, ...] = REFERENCES,
    record: bool = True,
) -> dict:
    """MPC on the evaluation protocol; metrics per reference, solve times, safety interventions.

    On the plant the safety layer's rate limit is set to the controller's own
    (``max_step_mm``), so any rate-limit intervention would show a violated constraint.
    ``realtime`` paces the plant backend at 40 Hz and counts missed deadlines. Plots and
    rollouts go to ``out``, and with ``record`` the results to ``out/mpc.json``.
    """
    spec = RunSpec(
        backend=backend,
        model_path=str(model_path),
        twin_config=twin_config or {},
        task="global",
        safety_max_step_mm=config.max_step_mm,
    )
    model = NarxModel.load(Path(model_path))
    config = config.for_channels(model.channels)
    results: dict = {"config": config.to_dict(), "backend": backend, "run_spec": spec.to_dict()}
    make = lambda b: controller_for(model, b, config)  # noqa: E731
    results.update(
        protocol_rollouts(
            make,
            spec,
            f"MPC (H = {config.horizon})",
            out,
            stem_of("mpc", backend),
            realtime,
            references,
        )
    )
    if out is not None and record:
        write_bytes_atomic(out / "mpc.json", json.dumps(results, indent=2).encode())
    return results


def policy_rollouts(
    model_path: Path,
    policies: dict[str, Path],
    folder: Path,
    twin_config: dict | None = None,
    backends: tuple[str, ...] = BACKENDS,
) -> dict:
    """Policy files (e.g. the students, the sim experts) on the evaluation protocol, on the
    model and on the plant: metrics and compute per step, per policy and backend."""
    results: dict = {}
    for backend in backends:
        spec = RunSpec(
            backend=backend, model_path=str(model_path), twin_config=twin_config or {}, task="global"
        )
        for name, path in policies.items():
            rollouts = protocol_rollouts(
                lambda _b, p=path: PolicyFile(p), spec, name, Path(folder), stem_of(name, backend)
            )
            results.setdefault(name, {})[backend] = rollouts
    return results


def controllers_on_protocol(
    model_path: Path,
    config: MpcConfig,
    policies: dict[str, Path],
    folder: Path,
    twin_config: dict | None = None,
) -> dict:
    """MPC beside the learned controllers (``policies``: name → policy file) on the
    evaluation protocol, on the model and on the twin, each with its compute per step:
    the pipeline's ``mpc`` stage. Writes ``folder/mpc.json`` (``controllers``: name →
    backend → reference → metrics) and a plot and rollout per run."""
    folder = Path(folder)
    runs = {
        backend: evaluate_mpc(model_path, config, backend, twin_config, folder, record=False)
        for backend in BACKENDS
    }
    controllers = {
        "mpc": {
            backend: {name: entry for name, entry in run.items() if name in REFERENCES}
            for backend, run in runs.items()
        },
        **policy_rollouts(model_path, policies, folder, twin_config),
    }
    payload = {
        "mpc_config": runs[BACKENDS[0]]["config"],  # the settings resolved for the model's widths
        "model": str(model_path),
        "policies": {name: str(path) for name, path in policies.items()},
        "controllers": controllers,
    }
    write_json_atomic(folder / "mpc.json", payload)
    return payload
