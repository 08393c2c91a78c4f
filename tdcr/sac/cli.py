"""``tdcr train``: SAC on the model or the plant, from scratch or warm-started."""

from __future__ import annotations

from pathlib import Path

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    given,
    json_option,
    out_option,
)
from tdcr.errors import about_file
from tdcr.io import load_json_object
from tdcr.policies.cli import (
    axes_option,
    backend_option,
    goal_option,
    invalid_option,
    make_spec,
    model_option,
    task_option,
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

    from tdcr.sac.callbacks import checked_evaluation_schedule, evaluation_schedule
    from tdcr.sac.config import SacConfig, SacRun, WarmStartConfig
    from tdcr.sac.training import TrainRun, train_run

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
    schedule = (checked_evaluation_schedule if given(context, "evaluations") else evaluation_schedule)(
        steps, evaluations, early=eval_early
    )
    init_policy = None if init == "random" else Path(init)
    sac_run = SacRun(config, steps, schedule, warm, init_policy, guide)
    run = TrainRun(spec=spec, sac=sac_run)
    emit(train_run(run, out, resume, checkpoint_every), as_json)
