"""``tdcr clone`` and ``tdcr mpc dagger``: students cloned from the experts or from MPC's labels."""

from __future__ import annotations

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    force_option,
    json_option,
    out_option,
    prepare_output,
    refuse_existing,
)
from tdcr.plant.factory import plant_config_from


@click.command("clone")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True)
@click.option(
    "--experts",
    "experts_path",
    type=EXISTING_FILE,
    required=True,
    help="experts.npz from `tdcr experts`.",
)
@out_option("runs/clone")
@click.option(
    "--plant/--no-plant",
    "on_plant",
    default=True,
    show_default=True,
    help="Also evaluate the student on the plant (the twin).",
)
@config_option
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the student's initial weights.")
@click.option("--max-epochs", type=click.IntRange(min=1), default=300, show_default=True)
@force_option
@json_option
def clone_command(
    model_path, experts_path, out, on_plant, config_path, seed, max_epochs, force, as_json
) -> None:
    """Replay the experts in the model env (demos.parquet) and clone them into a SAC actor (student.pt)."""
    from tdcr.imitation.students import clone_one_student

    refuse_existing(out, force, "demos.parquet", "student.pt", "clone.json")
    plant_config = plant_config_from(config_path) if on_plant else None
    emit(clone_one_student(model_path, experts_path, out, seed, max_epochs, plant_config), as_json)


@click.command("dagger")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True, help="NARX model file (.npz).")
@click.option(
    "--rounds", type=click.IntRange(min=0), default=4, show_default=True, help="Rounds after MPC's own."
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=8, show_default=True, help="Episodes per round."
)
@click.option(
    "--steps", type=click.IntRange(min=1), default=100, show_default=True, help="Steps per episode."
)
@click.option("--horizon", type=click.IntRange(min=1), default=20, show_default=True, help="MPC's horizon.")
@click.option("--max-epochs", type=click.IntRange(min=1), default=200, show_default=True)
@click.option(
    "--goal-commands",
    type=click.IntRange(min=0),
    default=64,
    show_default=True,
    help="Random start/goal pairs (settled on the model) besides the 3 x 3 grid's.",
)
@click.option(
    "--compare",
    "others",
    multiple=True,
    type=EXISTING_FILE,
    help="Policy files to evaluate beside the DAgger student (e.g. the cloned student.pt); repeatable.",
)
@click.option("--plant/--no-plant", default=True, show_default=True, help="Also evaluate on the twin.")
@config_option
@click.option("--seed", type=int, default=0, show_default=True)
@out_option("runs/dagger")
@force_option
@json_option
def dagger(
    model_path,
    rounds,
    episodes,
    steps,
    horizon,
    max_epochs,
    goal_commands,
    others,
    plant,
    config_path,
    seed,
    out,
    force,
    as_json,
) -> None:
    """DAgger student from MPC labels on the model, compared on the protocol (model, twin)."""
    from tdcr.control import MpcConfig
    from tdcr.imitation.dagger import DaggerConfig, dagger_study

    folder = prepare_output(out, force, "dagger.pt")
    config = DaggerConfig(
        rounds=rounds,
        episodes_per_round=episodes,
        episode_steps=steps,
        max_epochs=max_epochs,
        goal_commands=goal_commands,
        seed=seed,
    )
    twin = plant_config_from(config_path, None).to_dict() if plant else {}
    named = {path.stem: path for path in others}
    result = dagger_study(model_path, folder, config, MpcConfig(horizon=horizon), named, twin, plant)
    emit(result, as_json)
