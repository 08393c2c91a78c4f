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
@click.option(
    "--identification-samples",
    type=click.IntRange(min=1),
    default=None,
    metavar="N",
    help="Samples of the identification run (and the ensemble's) instead of the profile's length "
    "for this robot (quick: 6,000 for 2 motors × 3 outputs, as many per command→output path "
    "for others); fewer plant samples, a less accurate model (docs/usage.md).",
)
@out_option("runs/pipeline")
@config_option
@seed_option
@executor_option
@workers_option
@json_option
def pipeline(profile, identification_samples, out, config_path, seed, executor, workers, as_json) -> None:
    """collect → repair → analyze → identify → validate → calibrate → experts → clone → sim expert →
    study → report."""
    from tdcr.experiments.pipeline import PROFILES, run_pipeline

    twin = plant_config_from(config_path, seed)
    log = (lambda line: click.echo(line, err=True)) if as_json else click.echo
    result = run_pipeline(
        out,
        PROFILES[profile],
        twin,
        identification_samples=identification_samples,
        seed=twin.seed,
        executor=executor,
        workers=workers,
        log=log,
    )
    emit({key: result[key] for key in ("report", "summary", "seconds", "stages_run")}, as_json)


@click.command("study")
@click.argument(
    "name",
    type=click.Choice(["sample-complexity", "local", "global", "hysteresis", "identification-length"]),
)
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
@click.option(
    "--lengths",
    default=None,
    metavar="N,N,...",
    help="identification-length: identification run lengths in samples "
    "(default: 500,1000,2000,4000,6000,12000,36000).",
)
@click.option(
    "--excitations",
    default=None,
    metavar="KIND,...",
    help="identification-length: square and/or multisine (default: both).",
)
@click.option(
    "--sim-expert-steps",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="identification-length: model steps of each cell's APG sim expert (quick: 2500000); 0: none.",
)
@click.option(
    "--learning",
    "learning",
    multiple=True,
    metavar="STUDY.json[=SAMPLES]",
    help="identification-length: a SAC study's curves on the same axes; SAMPLES: the identification "
    "its warm-started arms cost (default: its pipeline's).",
)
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
    lengths,
    excitations,
    sim_expert_steps,
    learning,
    out,
    config_path,
    executor,
    workers,
    as_json,
) -> None:
    """Experiments on the plant: the sample-complexity study (fig. 4.13), local, global, hysteresis,
    and the identification-length study (controller error against total plant samples)."""
    from tdcr.experiments.named import named_study_config, run_hysteresis
    from tdcr.experiments.study import run_study, trial_specs

    out = out or Path("runs/study") / name
    length_options = {"--lengths": lengths, "--excitations": excitations, "--learning": learning}
    length_options["--sim-expert-steps"] = sim_expert_steps
    if name == "identification-length":
        refuse_options(
            name, {"--init": inits, "--arms": arms_path, "--episodes": episodes, "--evaluations": evaluations}
        )
        emit(identification_length(config_path, lengths, excitations, seeds, sim_expert_steps, learning, out,
                                   executor, workers), as_json)  # fmt: skip
        return
    refuse_options(name, length_options)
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


def refuse_options(name: str, options: dict) -> None:
    """Refuse options given that study ``name`` does not take (one line, exit 2)."""
    given_here = [option for option, value in options.items() if value]
    if given_here:
        raise click.UsageError(f"{', '.join(given_here)}: not an option of the {name} study")


def identification_length(config_path, lengths, excitations, seeds, sim_expert_steps, learning, out, executor,
                          workers) -> dict:  # fmt: skip
    """``tdcr study identification-length``: the study's grid from the options, checked before
    anything runs."""
    from tdcr.experiments.identification_length import run_length_study
    from tdcr.experiments.length_cells import LengthStudyConfig
    from tdcr.experiments.length_plots import parse_learning

    grid = {"seeds": seeds or 3, "sim_expert_steps": sim_expert_steps}
    if lengths:
        grid["lengths"] = tuple(_whole_numbers(lengths, "--lengths"))
    if excitations:
        grid["excitations"] = tuple(e.strip() for e in excitations.split(","))
    config = LengthStudyConfig(**grid, twin=plant_config_from(config_path).to_dict())
    studies = [parse_learning(item) for item in learning]
    return {
        key: value
        for key, value in run_length_study(config, out, studies, executor, workers).items()
        if key in ("rows", "plot")
    }


def _whole_numbers(text: str, option: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise click.BadParameter(f"comma-separated whole numbers. Got {text!r}", param_hint=option) from None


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
