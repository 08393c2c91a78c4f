"""``tdcr mpc``: model-predictive control on the identified NARX model."""

from __future__ import annotations

import functools

import click

from tdcr.clitools import (
    EXISTING_FILE,
    config_option,
    emit,
    force_option,
    json_option,
    out_option,
    prepare_output,
)
from tdcr.plant.factory import plant_config_from

BACKEND_OPTION = click.option(
    "--backend",
    type=click.Choice(["model", "plant"]),
    default="model",
    show_default=True,
    help="Where MPC runs: the model itself or the plant (the twin, behind the safety layer).",
)


def _weights(_context, _parameter, value: str | None) -> tuple[float, ...] | None:
    """``--tracking-weights`` as numbers (None: MpcConfig's default)."""
    if value is None:
        return None
    try:
        return tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"numbers separated by commas, e.g. 1,1,0.2. Got {value!r}") from None


def mpc_settings(command):
    """The options of :class:`tdcr.control.MpcConfig` that the commands expose, given to the
    command as one ``settings`` argument (defaults: MpcConfig's)."""

    @functools.wraps(command)
    def with_settings(
        *args,
        horizon,
        iterations,
        max_step_mm,
        move_weight,
        budget_ms,
        tracking_weights,
        goal_extrapolation,
        **kwargs,
    ):
        from tdcr.control import MpcConfig

        settings = MpcConfig(
            horizon=horizon,
            iterations=iterations,
            max_step_mm=max_step_mm,
            move_weight=move_weight,
            budget_s=None if budget_ms is None else budget_ms / 1e3,
            goal_extrapolation_steps=goal_extrapolation,
            **({} if tracking_weights is None else {"tracking_weights": tracking_weights}),
        )
        return command(*args, settings=settings, **kwargs)

    options = [
        click.option(
            "--horizon", type=click.IntRange(min=1), default=20, show_default=True, help="Steps optimised."
        ),
        click.option(
            "--iterations",
            type=click.IntRange(min=1),
            default=6,
            show_default=True,
            help="Levenberg–Marquardt iterations per solve at most.",
        ),
        click.option(
            "--max-step-mm",
            type=click.FloatRange(min=0, min_open=True),
            default=2.0,
            show_default=True,
            help="Rate limit per 25 ms step (mm); the safety layer enforces the same.",
        ),
        click.option(
            "--move-weight",
            type=click.FloatRange(min=0),
            default=0.05,
            show_default=True,
            help="Weight of command changes against tracking error.",
        ),
        click.option(
            "--tracking-weights",
            callback=_weights,
            default=None,
            help=(
                "One weight per goal coordinate, comma-separated (default: 1 each, z 0.2; the "
                "tip's x, y, z: 1,1,0.2)."
            ),
        ),
        click.option(
            "--goal-extrapolation",
            type=click.IntRange(min=0),
            default=0,
            show_default=True,
            help="Steps a smoothly moving goal's velocity is carried ahead over the horizon (0: held).",
        ),
        click.option(
            "--budget-ms",
            type=click.FloatRange(min=0, min_open=True),
            default=None,
            help="Wall-clock budget per solve; past it the warm start is applied (default: none).",
        ),
    ]
    for option in reversed(options):
        with_settings = option(with_settings)
    return with_settings


@click.group("mpc")
def mpc() -> None:
    """Receding-horizon control on the NARX model: the baseline for the learned controllers."""


@mpc.command("export")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True, help="NARX model file (.npz).")
@BACKEND_OPTION
@config_option
@mpc_settings
@out_option("runs/mpc")
@force_option
@json_option
def export(model_path, backend, config_path, settings, out, force, as_json) -> None:
    """Write MPC as a controller file (OUT/mpc_controller.json) for the backend: a residual
    guide for `tdcr train --guide` and study arms, and a controller for `tdcr evaluate`."""
    from tdcr.policies.mpc import CONTROLLER_FILE, export_mpc
    from tdcr.sysid.narx import NarxModel

    folder = prepare_output(out, force, CONTROLLER_FILE)
    twin = plant_config_from(config_path, None).to_dict() if backend == "plant" else {}
    path = export_mpc(model_path, settings, folder / CONTROLLER_FILE, backend, twin)
    resolved = settings.for_channels(NarxModel.load(model_path).channels)  # the weights for its widths
    emit({"controller": str(path), "backend": backend, "config": resolved.to_dict()}, as_json)


@mpc.command("evaluate")
@click.option("--model", "model_path", type=EXISTING_FILE, required=True, help="NARX model file (.npz).")
@BACKEND_OPTION
@config_option
@mpc_settings
@click.option(
    "--reference",
    type=click.Choice(["step", "skew", "both"]),
    default="both",
    show_default=True,
    help="The 12-goal step reference, its skew-sine version, or both.",
)
@click.option("--realtime", is_flag=True, help="Plant: pace at 40 Hz and count missed deadlines.")
@out_option("runs/mpc")
@force_option
@json_option
def evaluate(model_path, backend, config_path, settings, reference, realtime, out, force, as_json) -> None:
    """MPC on the 12-goal step and skew-sine references: metrics, solve times, plots."""
    from tdcr.policies.mpc import evaluate_mpc

    folder = prepare_output(out, force, "mpc.json")
    twin = plant_config_from(config_path, None).to_dict() if backend == "plant" else {}
    references = ("step", "skew") if reference == "both" else (reference,)
    result = evaluate_mpc(model_path, settings, backend, twin, folder, realtime, references)
    emit({name: result[name] for name in references}, as_json)
