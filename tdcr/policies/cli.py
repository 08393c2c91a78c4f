"""``tdcr evaluate`` and ``tdcr robustness``: a policy or controller file on the evaluation protocol,
and the options that say which run (backend, task, goal) every learner's command shares."""

from __future__ import annotations

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    force_option,
    json_option,
    out_option,
    refuse_existing,
)
from tdcr.plant.factory import plant_config_from

backend_option = click.option(
    "--backend",
    type=click.Choice(["model", "plant"]),
    default="model",
    show_default=True,
    help="Dynamics: the NARX model (--model) or the plant (the built-in twin).",
)
model_option = click.option(
    "--model",
    "model_path",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="NARX model file for the model backend.",
)
task_option = click.option(
    "--task", type=click.Choice(["local", "global", "track"]), default="local", show_default=True
)
goal_option = click.option(
    "--goal",
    type=float,
    nargs=3,  # the command line's goal is a tip's x y z; a goal of other widths: RunSpec.goal_mm
    default=None,
    help="Local goal x y z (mm); default: where the backend's tip settles at 4 mm on every motor.",
)
axes_option = click.option(
    "--reward-axes",
    default="xyz",
    show_default=True,
    help="Goal coordinates in the reward, by the backend's output names: letters (the endoscope's; "
    "the thesis's global plant policy: xz), or names of more letters comma-separated (y1,y3).",
)
invalid_option = click.option(
    "--invalid",
    "invalid_mode",
    type=click.Choice(["extrapolate", "valid_only"]),
    default="extrapolate",
    show_default=True,
    help="Plant: extrapolate invalid readings (eq. 3.7) or wait for valid ones.",
)


def make_spec(backend, model_path, config_path, task, goal, reward_axes, invalid_mode, **extra):
    from tdcr.policies.setup import RunSpec

    twin = plant_config_from(config_path).to_dict() if backend == "plant" else {}
    return RunSpec(
        backend=backend,
        model_path=model_path,
        twin_config=twin,
        task=task,
        goal_mm=tuple(goal) if goal else None,
        reward_axes=reward_axes,
        invalid_mode=invalid_mode,
        **extra,
    )


@click.command("evaluate")
@click.argument("policy", type=EXISTING_FILE)
@backend_option
@model_option
@config_option
@task_option
@goal_option
@axes_option
@invalid_option
@click.option(
    "--reference",
    type=click.Choice(["step", "skew"]),
    default="step",
    show_default=True,
    help="Global/track: the 12-goal step reference or its skew-sine version.",
)
@out_option("runs/evaluate")
@force_option
@json_option
def evaluate(policy, reference, out, force, as_json, **spec_options) -> None:
    """Run a policy file (or an MPC controller file of `tdcr mpc export`) deterministically:
    metrics (mm) and a plot like thesis figs. 4.11/4.12."""
    from tdcr.policies.evaluate import evaluate_policy

    refuse_existing(out, force, "rollout.npz", "rollout.png")
    emit(evaluate_policy(policy, make_spec(**spec_options), reference, out), as_json)


@click.command("robustness")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True)
@click.option("--experts", "experts_path", type=EXISTING_FILE, required=True)
@click.option(
    "--policy",
    "policy_path",
    type=EXISTING_FILE,
    required=True,
    help="The sim expert's policy file.",
)
@config_option
@click.option("--repeats", type=click.IntRange(min=1), default=5, show_default=True)
@out_option("runs/robustness")
@force_option
@json_option
def robustness(model_path, experts_path, policy_path, config_path, repeats, out, force, as_json) -> None:
    """Open-loop replay on the plant of an expert and a sim-expert trajectory, N× each (figs. 4.6, 4.7)."""
    from tdcr.policies.robustness import run_robustness

    refuse_existing(out, force, "robustness.json")
    plant_config = plant_config_from(config_path)
    emit(run_robustness(model_path, experts_path, policy_path, plant_config, out, repeats), as_json)
