"""``tdcr train`` and ``tdcr evaluate``: SAC on the model or the plant, and the evaluation protocol."""

from __future__ import annotations

from pathlib import Path

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    force_option,
    given,
    json_option,
    out_option,
    refuse_existing,
)
from tdcr.errors import about_file
from tdcr.io import load_json_object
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
    nargs=3,
    default=None,
    help="Local goal x y z (mm); default: where the backend settles at (4, 4) mm.",
)
axes_option = click.option(
    "--reward-axes",
    default="xyz",
    show_default=True,
    help="Axes in the reward (the thesis's global plant policy: xz).",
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
    from tdcr.agents.setup import RunSpec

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


@click.command("train")
@backend_option
@model_option
@config_option
@task_option
@goal_option
@axes_option
@invalid_option
@click.option(
    "--init",
    default="random",
    show_default=True,
    help="'random' or a policy file whose weights initialise the actor (critics stay random).",
)
@click.option(
    "--steps", type=click.IntRange(min=1), default=20_000, show_default=True, help="Environment steps."
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--evaluations",
    type=click.IntRange(min=2),
    default=13,
    show_default=True,
    help="Deterministic evaluations over the run, the first at step 0.",
)
@click.option(
    "--eval-early",
    type=click.FloatRange(min=1.0),
    default=2.0,
    show_default=True,
    help="Spacing exponent of the evaluations: 1 even, larger = denser early.",
)
@click.option(
    "--checkpoint-every",
    type=click.IntRange(min=0),
    default=2000,
    show_default=True,
    help="Steps between checkpoints (0: none).",
)
@click.option(
    "--utd",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Gradient steps per environment step.",
)
@click.option(
    "--sac-config",
    type=EXISTING_FILE,
    default=None,
    help="JSON of SacConfig fields overriding the SB2 defaults.",
)
@click.option(
    "--warm-start",
    "warm_start_path",
    type=EXISTING_FILE,
    default=None,
    help="JSON of WarmStartConfig fields: prior data, critic pretraining, prior regularisation, guide.",
)
@click.option(
    "--guide",
    type=EXISTING_FILE,
    default=None,
    help="Policy file, or MPC controller file (`tdcr mpc export`), of the residual base or "
    "jump-start guide (warm-start 'guide' mode).",
)
@out_option("runs/train")
@click.option(
    "--resume",
    is_flag=True,
    help="Continue the run in --out from its last checkpoint (with the options it was started with).",
)
@json_option
@click.pass_context
def train(
    context: click.Context,
    backend,
    model_path,
    config_path,
    task,
    goal,
    reward_axes,
    invalid_mode,
    init,
    steps,
    seed,
    evaluations,
    eval_early,
    checkpoint_every,
    utd,
    sac_config,
    warm_start_path,
    guide,
    out,
    resume,
    as_json,
) -> None:
    """Train SAC (Stable-Baselines3) on the model or the plant; writes policy.pt, model.zip, logs.

    ``--seed`` and ``--utd`` override a ``--sac-config`` file only when given."""
    from dataclasses import replace

    from tdcr.agents.callbacks import checked_evaluation_schedule, evaluation_schedule
    from tdcr.agents.config import SacConfig, WarmStartConfig
    from tdcr.agents.training import TrainRun, train_run

    spec = make_spec(backend, model_path, config_path, task, goal, reward_axes, invalid_mode)
    with about_file(sac_config):
        config = SacConfig.from_dict(load_json_object(sac_config)) if sac_config else SacConfig()
    options = {"seed": ("seed", seed), "utd": ("gradient_steps", utd)}
    config = replace(
        config, **{field: v for name, (field, v) in options.items() if not sac_config or given(context, name)}
    )
    with about_file(warm_start_path):
        warm = (
            WarmStartConfig.from_dict(load_json_object(warm_start_path))
            if warm_start_path
            else WarmStartConfig()
        )
    run = TrainRun(
        spec=spec,
        sac=config,
        warm=warm,
        total_steps=steps,
        schedule=(checked_evaluation_schedule if given(context, "evaluations") else evaluation_schedule)(
            steps, evaluations, early=eval_early
        ),
        init_policy=None if init == "random" else Path(init),
        guide=guide,
    )
    emit(train_run(run, out, resume, checkpoint_every), as_json)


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
    from tdcr.agents.evaluate import evaluate_policy

    refuse_existing(out, force, "rollout.npz", "rollout.png")
    emit(evaluate_policy(policy, make_spec(**spec_options), reference, out), as_json)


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
    from tdcr.experiments.students import clone_one_student

    refuse_existing(out, force, "demos.parquet", "student.pt", "clone.json")
    plant_config = plant_config_from(config_path) if on_plant else None
    emit(clone_one_student(model_path, experts_path, out, seed, max_epochs, plant_config), as_json)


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
    from tdcr.agents.robustness import run_robustness

    refuse_existing(out, force, "robustness.json")
    plant_config = plant_config_from(config_path)
    emit(run_robustness(model_path, experts_path, policy_path, plant_config, out, repeats), as_json)
