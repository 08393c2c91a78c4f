"""The ``tdcr`` command line: a thin root that mounts each stage's command group.

Every command that produces numbers prints a table for people, or one JSON object on
stdout with ``--json``. User errors (bad config, existing output, invalid input) print one
line and exit with status 2; ``tdcr --debug ...`` shows the traceback instead.
"""

from __future__ import annotations

import sys

import click

from tdcr import __version__
from tdcr.agents.cli import clone_command, evaluate, robustness, train
from tdcr.agents.mpc_cli import mpc
from tdcr.experiments.cli import pipeline, study
from tdcr.experts.cli import experts
from tdcr.plant import ConfigError, InvalidCommandError, PlantError
from tdcr.plant.bench_cli import bench
from tdcr.plant.cli import plant
from tdcr.sysid.cli import sysid

USER_ERRORS = (
    ConfigError,
    InvalidCommandError,
    PlantError,
    FileExistsError,
    FileNotFoundError,
    ValueError,
    RuntimeError,
)
"""Exceptions that describe a problem with the user's input or data, reported without traceback."""


@click.group()
@click.version_option(__version__, prog_name="tdcr")
@click.option("--debug", is_flag=True, help="Show full tracebacks for errors.")
@click.pass_context
def cli(context: click.Context, debug: bool) -> None:
    """tdcr: take a tendon-driven continuum robot from no model to a learned controller.

    Stages: plant (twin + interface) → sysid → experts → envs → agents → experiments → report.
    """
    context.obj = {"debug": debug}


cli.add_command(plant)
cli.add_command(bench)
cli.add_command(sysid)
cli.add_command(experts)
cli.add_command(clone_command)
cli.add_command(train)
cli.add_command(evaluate)
cli.add_command(robustness)
cli.add_command(study)
cli.add_command(pipeline)
cli.add_command(mpc)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, turning user errors into one line and exit status 2."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        cli.main(args=args, prog_name="tdcr", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as error:
        error.show()
        return error.exit_code
    except USER_ERRORS as error:
        if debug:
            raise
        click.echo(f"error: {error}", err=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
