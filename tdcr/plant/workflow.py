"""The plant's workflows: the steps of ``tdcr plant ...`` and the pipeline's plant stage.

Each function runs one step and returns the JSON payload the command prints; the command
line (:mod:`tdcr.plant.cli`) only parses options and calls one of them.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from tdcr.io import write_json_atomic, write_text_atomic
from tdcr.plant import MujocoTwin, TwinConfig
from tdcr.plant.factory import build_plant
from tdcr.plant.sections import resolve_sections

SINGLE_SECTION_TENDONS = "A (+x), B (+y), C (-y) = -B, D (-x) = -A"


def tendon_description(config: TwinConfig) -> str:
    """Where each tendon is and which move together, in words (``tdcr plant info``)."""
    sections = resolve_sections(config)
    if len(sections) == 1:
        return SINGLE_SECTION_TENDONS
    return "; ".join(
        f"section {s.number} ({1000 * s.length_m:g} mm, {s.n_segments} segments): "
        f"A{s.number} at {math.degrees(s.tendon_angle_rad):g}°, B{s.number} at "
        f"{math.degrees(s.tendon_angle_rad) + 90:g}°, C{s.number} = -B{s.number}, D{s.number} = -A{s.number}"
        for s in sections
    )


def plant_info_payload(config: TwinConfig) -> dict[str, Any]:
    """Limits, measured workspace and key parameters of the twin."""
    limits = MujocoTwin(config).limits.to_dict()
    channels = limits.pop("channels")
    sections = resolve_sections(config)
    several = {"sections": len(sections), "joint_sensor": config.joint_sensor} if len(sections) > 1 else {}
    return {
        **limits,
        "commands": ", ".join(f"{c['name']} ({c['unit']})" for c in channels["commands"]),
        "outputs": ", ".join(f"{c['name']} ({c['unit']}, {c['sensor']})" for c in channels["outputs"]),
        "tendons": tendon_description(config),
        **several,
        "backbone_length_mm": 1000 * config.backbone_length_m,
        "n_segments": config.n_segments,
        "joint_stiffness_nm_rad": config.joint_stiffness_nm_rad,
        "transport_delay_s": config.transport_delay_s,
        "motor_timeconst_s": config.motor_timeconst_s,
        "friction_play_mm": config.friction_play_mm,
        "creep_timeconst_s": config.creep_timeconst_s,
        "physics_timestep_s": config.physics_timestep_s,
        "seed": config.seed,
    }


def export_mjcf(config: TwinConfig, path: Path) -> Path:
    """Write the twin's MJCF to ``path`` (atomically), for MuJoCo's viewer."""
    from tdcr.plant.mjcf import build_mjcf

    write_text_atomic(Path(path), build_mjcf(config))
    return Path(path)


def run_sweep(config: TwinConfig, folder: Path, grid: int, extent: float) -> dict[str, Any]:
    from tdcr.plant.figures import plot_sweep
    from tdcr.plant.sweep import steady_state_sweep

    result = steady_state_sweep(build_plant(config), n_per_axis=grid, extent=extent, progress=True)
    result.to_csv(folder / "sweep.csv")
    plot_sweep(result, folder / "sweep.png")
    config.save(folder / "config.json")
    payload = {
        "grid": grid,
        "extent": extent,
        "points": len(result.positions_mm),
        "range_mm": {
            name: [float(result.positions_mm[:, i].min()), float(result.positions_mm[:, i].max())]
            for i, name in enumerate(result.output_names)
        },
        "files": {"data": str(folder / "sweep.csv"), "plot": str(folder / "sweep.png")},
        "safety": result.safety,
    }
    write_json_atomic(folder / "sweep.json", payload)
    return payload


def run_characterise(config: TwinConfig, folder: Path) -> dict[str, Any]:
    from tdcr.plant.characterise import characterise
    from tdcr.plant.figures import plot_characterisation

    started = time.perf_counter()
    result = characterise(config, progress=True)
    plots = plot_characterisation(result, folder)
    config.save(folder / "config.json")
    payload = {
        **result.metrics(),
        "plots": {name: str(path) for name, path in plots.items()},
        "wall_time_s": time.perf_counter() - started,
    }
    write_json_atomic(folder / "characterisation.json", payload)
    return payload


def run_demo(config: TwinConfig, folder: Path) -> dict[str, Any]:
    """``tdcr plant demo``: info, a 5×5 sweep and the fidelity report into ``folder``, with
    ``demo.json`` holding all three."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    payload = {
        "info": plant_info_payload(config),
        "sweep": run_sweep(config, folder, 5, 1.0),
        "characterisation": run_characterise(config, folder),
    }
    write_json_atomic(folder / "demo.json", payload)
    return payload
