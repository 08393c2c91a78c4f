"""``tdcr plant ...``: limits, sweeps, the fidelity report and the MJCF of the twin."""

from __future__ import annotations

from pathlib import Path

import click

from tdcr.clitools import (
    config_option,
    emit,
    force_option,
    json_option,
    out_option,
    prepare_output,
    seed_option,
)
from tdcr.plant.factory import plant_config_from, twin_config_from
from tdcr.plant.workflow import export_mjcf, plant_info_payload, run_characterise, run_demo, run_sweep


@click.group()
def plant() -> None:
    """The plant: the MuJoCo twin of the endoscope, its limits, sweeps and fidelity report."""


@plant.command("info")
@config_option
@seed_option
@json_option
def plant_info(config_path: Path | None, seed: int | None, as_json: bool) -> None:
    """Parameters, limits and the measured workspace (mm ranges at ±limit)."""
    emit(plant_info_payload(twin_config_from(config_path, seed)), as_json)


@plant.command("export")
@config_option
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("tdcr_twin.xml"),
    show_default=True,
    help="Where to write the MJCF.",
)
@force_option
def plant_export(config_path: Path | None, out: Path, force: bool) -> None:
    """Write the twin's MJCF, to open in MuJoCo's viewer (python -m mujoco.viewer --mjcf FILE)."""
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to overwrite")
    click.echo(f"wrote {export_mjcf(twin_config_from(config_path), out)}")


@plant.command("sweep")
@config_option
@seed_option
@click.option("--grid", type=click.IntRange(min=2), default=5, show_default=True, help="Points per axis.")
@click.option(
    "--extent",
    type=click.FloatRange(0, 1, min_open=True),
    default=1.0,
    show_default=True,
    help="Fraction of the tendon limit the grid spans.",
)
@out_option("runs/sweep")
@force_option
@json_option
def plant_sweep(config_path, seed, grid, extent, out, force, as_json) -> None:
    """Steady states over a grid of tendon displacements (thesis fig. 3.10): CSV + plot."""
    folder = prepare_output(out, force, "sweep.csv")
    emit(run_sweep(plant_config_from(config_path, seed), folder, grid, extent), as_json)


@plant.command("characterise")
@config_option
@seed_option
@out_option("runs/characterise")
@force_option
@json_option
def plant_characterise(config_path, seed, out, force, as_json) -> None:
    """The twin's fidelity report: delay, ringing, stiction loop, creep, dropouts (plots + JSON)."""
    config = twin_config_from(config_path, seed)
    emit(run_characterise(config, prepare_output(out, force, "characterisation.json")), as_json)


@plant.command("demo")
@config_option
@seed_option
@out_option("runs/demo")
@json_option
def plant_demo(config_path, seed, out, as_json) -> None:
    """Info, a 5×5 sweep and the fidelity report into --out (what `make demo` runs)."""
    emit(run_demo(twin_config_from(config_path, seed), out), as_json)
