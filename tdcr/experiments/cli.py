"""``tdcr pipeline`` and ``tdcr study``: the main job and the experiments."""

from __future__ import annotations

from pathlib import Path

import click

from tdcr.clitools import (
    EXISTING_FILE,
    OUT_DIR,
    config_option,
    emit,
    executor_option,
    json_option,
    out_option,
    seed_option,
    workers_option,
)
from tdcr.errors import TdcrError, about_file
from tdcr.io import load_json_object
from tdcr.plant.factory import plant_config_from, twin_config_from


@click.command("pipeline")
@click.option("--profile", type=click.Choice(["quick", "thesis"]), default="quick", show_default=True)
@out_option("runs/pipeline")
@config_option
@seed_option
@executor_option
@workers_option
@json_option
def pipeline(profile, out, config_path, seed, executor, workers, as_json) -> None:
    """collect → repair → analyze → identify → validate → calibrate → experts → clone → sim expert →
    study → report."""
    from tdcr.experiments.pipeline import PROFILES, run_pipeline

    twin = plant_config_from(config_path, seed)
    log = (lambda line: click.echo(line, err=True)) if as_json else click.echo
    result = run_pipeline(
        out, PROFILES[profile], twin, seed=twin.seed, executor=executor, workers=workers, log=log
    )
    emit({key: result[key] for key in ("report", "summary", "seconds", "stages_run")}, as_json)


@click.command("study")
@click.argument("name", type=click.Choice(["sample-complexity", "local", "global", "hysteresis"]))
@click.option(
    "--init",
    "inits",
    multiple=True,
    metavar="ARM=FILE[,FILE...]",
    help="A warm-start arm: a policy file for every seed, or one for all (sample-complexity).",
)
@click.option(
    "--arms",
    "arms_path",
    type=EXISTING_FILE,
    default=None,
    help="JSON object: arm name → Arm fields (init, guide, warm, sac, spec), added to random and --init.",
)
@click.option(
    "--seeds", type=click.IntRange(min=1), default=None, help="Default: 5 (sample-complexity), 1 otherwise."
)
@click.option(
    "--episodes", type=click.IntRange(min=1), default=None, help="Default: 300 (500 for local/global)."
)
@click.option("--evaluations", type=click.IntRange(min=2), default=None, help="Default: 13 (20 for global).")
@click.option("--eval-early", type=click.FloatRange(min=1.0), default=2.0, show_default=True)
@click.option("--out", type=OUT_DIR, default=None)
@config_option
@executor_option
@workers_option
@json_option
def study(
    name,
    inits,
    arms_path,
    seeds,
    episodes,
    evaluations,
    eval_early,
    out,
    config_path,
    executor,
    workers,
    as_json,
) -> None:
    """Experiments on the plant: the sample-complexity study (fig. 4.13), local, global, hysteresis."""
    from tdcr.experiments.named import named_study_config, run_hysteresis
    from tdcr.experiments.study import run_study, trial_specs

    out = out or Path("runs/study") / name
    if name == "hysteresis":
        emit(run_hysteresis(twin_config_from(config_path), out), as_json)
        return
    arms: dict = {"random": None}
    for item in inits:
        arm, _, files = item.partition("=")
        arms[arm] = files.split(",")  # one file serves every seed
    if arms_path is not None:
        arms.update(read_arms(arms_path))
    config = named_study_config(
        name, plant_config_from(config_path), arms, seeds, episodes, evaluations, eval_early
    )
    with about_file(arms_path):  # the arms' settings merged with the study's, checked now
        trial_specs(config, out)
    emit(run_study(config, out, executor, workers), as_json)


def read_arms(path: Path) -> dict:
    """Arms from a JSON file (name → :class:`tdcr.experiments.study.Arm` fields); errors name the
    file and the arm."""
    from tdcr.experiments.study import Arm

    arms = {}
    for name, value in load_json_object(path).items():
        try:
            arms[name] = Arm.from_value(value)
        except (TypeError, ValueError) as error:
            raise TdcrError(f"{path}: arm {name!r}: {error}") from None
    return arms
