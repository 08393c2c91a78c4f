"""One cell of the identification-length study: one identification of the plant and the
controllers on it.

A cell identifies the plant from an excitation run of ``length`` samples (square or
multisine, from an excitation seed) with the pipeline's own stages
(:data:`tdcr.experiments.sysid_stages.IDENTIFICATION_STAGES`), run by the pipeline's runner in
the cell's folder (so a killed cell resumes at its last finished stage), then runs MPC on
that model closed loop on the plant and, with a budget, the APG sim expert trained on it,
zero-shot on the plant. ``cell.json``, written last, holds its figures; the study
(:mod:`tdcr.experiments.identification_length`) reads them back on a rerun.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tdcr.errors import TdcrError, refuse_unknown_keys
from tdcr.experiments import sysid_stages
from tdcr.experiments.profiles import PROFILES, Profile
from tdcr.experiments.runner import Context, Stage, run_stages
from tdcr.io import first_line, load_json_object, write_json_atomic
from tdcr.plant import TwinConfig
from tdcr.plant.factory import PlantConfig, plant_config_from_dict
from tdcr.plant.interface import PlantError

THESIS_LENGTHS = (500, 1_000, 2_000, 4_000, 6_000, 12_000, 36_000)
"""Identification lengths of the study (40 Hz: 12.5 s to the thesis's 15 min)."""
EXCITATIONS = ("square", "multisine")
"""Excitations a cell can use (:class:`tdcr.sysid.excitation.ExcitationConfig`)."""
CELL_RESULT = "cell.json"
"""Written last: its presence means the cell is done."""
CELL_SPEC = "cell_spec.json"
"""Written when a cell starts: what defines it (a rerun with other options is refused)."""


PROFILE_BUDGETS = (
    "validation_samples",
    "br_epochs",
    "lm_epochs",
    "mpc_horizon",
    "mpc_iterations",
    "sim_expert_steps",
    "sim_expert_evaluations",
)
"""The study's settings that are a pipeline profile's budgets of the same name."""


@dataclass(frozen=True)
class LengthStudyConfig:
    """The grid and the budgets of an identification-length study (defaults: the issue's grid
    with the quick profile's NARX and MPC budgets, no sim expert)."""

    lengths: tuple[int, ...] = THESIS_LENGTHS
    """Identification run lengths (samples at 40 Hz)."""
    excitations: tuple[str, ...] = EXCITATIONS
    seeds: int = 3
    """Excitation seeds per (length, excitation); each cell's NARX and sim expert use the same seed."""
    validation_samples: int = 1_200
    """Samples of each cell's separate validation run (measures the model; not counted)."""
    br_epochs: int = 15
    """NARX stage 1 epoch cap (the quick profile's)."""
    lm_epochs: int = 5
    """NARX stage 2 epoch cap (the quick profile's)."""
    mpc_horizon: int = 20
    """MPC's horizon (commands of 25 ms)."""
    mpc_iterations: int = 3
    """Levenberg–Marquardt iterations per MPC solve at most."""
    sim_expert_steps: int = 0
    """Model steps of each cell's APG sim expert (quick profile: 2,500,000); 0: none."""
    sim_expert_evaluations: int = 6
    twin: dict = field(default_factory=lambda: TwinConfig().to_dict())
    """The plant (a twin or bench config's dict)."""

    def __post_init__(self) -> None:
        shortest = sysid_stages.shortest_identification(PROFILES["quick"])  # a cell's fit is the pipeline's
        if not self.lengths or any(not isinstance(n, int) or n < shortest for n in self.lengths):
            raise TdcrError(
                f"lengths must be whole numbers of samples, each >= {shortest}. Got {list(self.lengths)}"
            )
        unknown = [e for e in self.excitations if e not in EXCITATIONS]
        if unknown or not self.excitations:
            raise TdcrError(f"excitations must be some of {list(EXCITATIONS)}. Got {list(self.excitations)}")
        for name in ("seeds", "validation_samples", "br_epochs", "mpc_horizon", "mpc_iterations"):
            if getattr(self, name) < 1:
                raise TdcrError(f"{name} must be >= 1. Got {getattr(self, name)}")
        if self.lm_epochs < 0 or self.sim_expert_steps < 0 or self.sim_expert_evaluations < 2:
            raise TdcrError("lm_epochs and sim_expert_steps must be >= 0 and sim_expert_evaluations >= 2")

    @property
    def plant(self) -> PlantConfig:
        return plant_config_from_dict(self.twin)

    def profile(self, length: int) -> Profile:
        """The pipeline profile a cell of ``length`` samples runs its stages with."""
        budgets = {name: getattr(self, name) for name in PROFILE_BUDGETS}
        return replace(
            PROFILES["quick"],
            name=f"identification-length-{length}",
            identification_samples=length,
            **budgets,
        )

    @classmethod
    def from_profile(cls, profile: Profile, twin: PlantConfig) -> LengthStudyConfig:
        """A pipeline profile's study: its ``length_study_*`` grid and its own budgets, on ``twin``."""
        return cls(
            lengths=profile.length_study_lengths,
            excitations=profile.length_study_excitations,
            seeds=profile.length_study_seeds,
            twin=twin.to_dict(),
            **{name: getattr(profile, name) for name in PROFILE_BUDGETS if name not in ("sim_expert_steps",)},
        )

    def to_dict(self) -> dict:
        return {**asdict(self), "lengths": list(self.lengths), "excitations": list(self.excitations)}

    @classmethod
    def from_dict(cls, values: dict) -> LengthStudyConfig:
        refuse_unknown_keys(values, cls.__dataclass_fields__, "unknown identification-length setting(s):")
        return cls(
            **{
                **values,
                **{k: tuple(values[k]) for k in ("lengths", "excitations") if k in values},
            }
        )


def cell_record(cell: dict[str, Any]) -> dict[str, Any]:
    """What defines a cell's result: its description without the folder it runs in."""
    return json.loads(json.dumps({k: v for k, v in cell.items() if k != "folder"}))


def collect_with(excitation: str):
    """The pipeline's collect stage with this cell's excitation."""
    return lambda ctx: sysid_stages.collect_stage(ctx, excitation)


def mpc_cell_stage(ctx: Context) -> dict:
    """MPC on the cell's model, closed loop on the plant: the local task's evaluator (one
    episode to the local goal, scored by its steady-state error as a study's curves are) and
    the 12-goal step and skew-sine protocol, beside the lag bound of the plant's measured lag."""
    from tdcr.apg.sim_expert import lag_bound
    from tdcr.control import MpcConfig
    from tdcr.policies.mpc import CONTROLLER_FILE, evaluate_mpc, export_mpc
    from tdcr.policies.policy_file import load_controller
    from tdcr.policies.protocol import protocol_reference
    from tdcr.policies.setup import RunSpec, assemble

    model, twin = ctx.path("sysid/model.npz"), ctx.twin.to_dict()
    config = MpcConfig(horizon=ctx.profile.mpc_horizon, iterations=ctx.profile.mpc_iterations)
    controller = export_mpc(model, config, ctx.path("mpc") / CONTROLLER_FILE, "plant", twin)
    local = assemble(RunSpec(backend="plant", model_path=str(model), twin_config=twin, task="local"))
    protocol = evaluate_mpc(model, config, "plant", twin, ctx.path("mpc"), record=False)
    skew = protocol_reference(assemble(RunSpec(backend="plant", twin_config=twin, task="global")), "skew")
    lag = sysid_stages.measured_lag_steps(ctx)
    payload = {
        "local": local.evaluator(load_controller(controller)),
        "step": protocol["step"],
        "skew": protocol["skew"],
        "lag_bound": {"lag_steps": lag, **lag_bound(skew, lag)},
    }
    write_json_atomic(ctx.path("mpc/mpc.json"), payload)
    return payload


def cell_stages(cell: dict[str, Any]) -> list[Stage]:
    """The pipeline's stages a cell runs (the sim expert only with a budget)."""
    from tdcr.experiments.model_stages import sim_expert_stage

    collect, *rest = sysid_stages.IDENTIFICATION_STAGES
    mpc = Stage(
        "mpc", ("mpc_horizon", "mpc_iterations"), ("identify", "analyze"), ("mpc/mpc.json",), mpc_cell_stage
    )
    sysid = [replace(collect, run=collect_with(cell["excitation"])), *rest, mpc]
    if cell["sim_expert_steps"] == 0:
        return sysid
    expert = Stage(
        "sim_expert",
        ("sim_expert_steps", "sim_expert_evaluations"),
        ("identify", "analyze"),
        ("sim_expert/sim_expert.json",),
        sim_expert_stage,
    )
    return [*sysid, expert]


def run_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """Identify, validate and control the plant as ``cell`` says; returns (and writes last)
    ``cell.json``: the NARX validation errors, MPC's and the sim expert's on the plant; or,
    where the plant stopped the cell (:class:`~tdcr.plant.interface.PlantError`: the safety
    layer's stop in a recording, a divergence), ``failed`` with the reason (a rerun reads it
    back; delete the cell's folder to try again)."""
    import torch

    torch.set_num_threads(1)
    folder = Path(cell["folder"])
    if (folder / CELL_RESULT).exists():
        return read_cell_result(folder / CELL_RESULT, cell)
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / CELL_SPEC, cell_record(cell))
    config = LengthStudyConfig.from_dict(
        {k: v for k, v in cell.items() if k in LengthStudyConfig.__dataclass_fields__}
    )
    profile = config.profile(cell["length"])
    identity = {key: cell[key] for key in ("length", "excitation", "seed")}
    try:
        run_stages(cell_stages(cell), folder, profile, config.plant, seed=cell["seed"], log=lambda _: None)
    except PlantError as error:  # the plant stopped this cell (a safe stop, a divergence): a result too
        failed = {**identity, "failed": first_line(error)}
        write_json_atomic(folder / CELL_RESULT, failed)
        return failed
    validation = load_json_object(folder / "sysid/validation.json")
    mpc = load_json_object(folder / "mpc/mpc.json")
    result = {
        **identity,
        "narx": narx_figures(validation),
        "mpc": {
            "local_steady_state_error_mm": mpc["local"]["score_mm"],
            "step_steady_state_error_mm": mpc["step"]["steady_state_error_mm"],
            "skew_rms_error_mm": mpc["skew"]["rms_error_mm"],
            "solve_p99_ms": max(mpc[k]["compute_p99_ms"] for k in ("step", "skew")),
            "safety_interventions": sum(
                sum(mpc[k]["safety_interventions"].values()) for k in ("step", "skew")
            ),
            "lag_bound_rms_mm": mpc["lag_bound"]["rms_error_mm"],
        },
    }
    if (folder / "sim_expert/sim_expert.json").exists() and cell["sim_expert_steps"] > 0:
        rollouts = load_json_object(folder / "sim_expert/sim_expert.json")["rollouts"]
        result["sim_expert"] = {
            "step_steady_state_error_mm": rollouts["plant"]["steady_state_error_mm"],
            "skew_rms_error_mm": rollouts["plant_skew"]["rms_error_mm"],
        }
    write_json_atomic(folder / CELL_RESULT, result)
    return result


def narx_figures(validation: dict) -> dict:
    """The validation figures a cell keeps, ``None`` where the model's free run diverged (a
    short identification's may), with ``diverged`` saying whether it did."""
    figures = {
        key: {axis: value if np.isfinite(value) else None for axis, value in validation[key].items()}
        for key in ("free_run_rmse_mm", "free_run_max_error_percent_of_range", "one_step_rmse_mm")
    }
    diverged = any(value is None for value in figures["free_run_rmse_mm"].values())
    return {**figures, "diverged": diverged}


CELL_RESULT_KEYS = ("length", "excitation", "seed", "narx", "mpc", "sim_expert", "failed")


def read_cell_result(path: Path, cell: dict[str, Any]) -> dict[str, Any]:
    """A finished cell's ``cell.json``, checked: its length, excitation and seed, and finite MPC figures."""
    result = load_json_object(path)
    refuse_unknown_keys(result, CELL_RESULT_KEYS, f"{path}: unknown entries")
    mpc = result.get("mpc")
    fits = all(result.get(k) == cell[k] for k in ("length", "excitation", "seed"))
    if (
        fits
        and isinstance(result.get("failed"), str)
        and set(result) == {"length", "excitation", "seed", "failed"}
    ):
        return result
    fits = fits and isinstance(result.get("narx"), dict) and isinstance(result["narx"].get("diverged"), bool)
    fits = fits and isinstance(mpc, dict)
    fits = fits and all(isinstance(mpc.get(k), int | float) and np.isfinite(mpc[k]) for k in MPC_FIGURES)
    if not fits:
        raise TdcrError(
            f"{path}: not the result of cell {Path(cell['folder']).name} (it needs its length, excitation "
            f"and seed, narx with 'diverged', and mpc with finite {list(MPC_FIGURES)}); delete its folder "
            "to run it again"
        )
    return result


MPC_FIGURES = (
    "local_steady_state_error_mm",
    "step_steady_state_error_mm",
    "skew_rms_error_mm",
    "lag_bound_rms_mm",
)
"""The controller figures a cell reports on the plant (mm)."""
