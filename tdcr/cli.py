"""The ``tdcr`` command line: a thin root that mounts each stage's command group.

Every command that produces numbers prints a table for people, or one JSON object on
stdout with ``--json``. User errors (tdcr's own error types: bad config, bad or missing
files, existing output, invalid input) print one line and exit with status 2; ``tdcr --debug
...`` shows the traceback instead. Any other exception is a bug in tdcr: it shows its
traceback and exits with status 1.
"""

from __future__ import annotations

import sys
import traceback

import click

from tdcr import __version__
from tdcr.errors import TdcrError
from tdcr.experiments.cli import pipeline, study
from tdcr.experts.cli import experts
from tdcr.imitation.cli import clone_command, dagger
from tdcr.plant import InvalidCommandError, PlantError
from tdcr.plant.bench_cli import bench
from tdcr.plant.cli import plant
from tdcr.policies.cli import evaluate, robustness
from tdcr.policies.mpc_cli import mpc
from tdcr.sac.cli import train
from tdcr.sysid.cli import calibrate_command, sysid
from tdcr.sysid.train import TrainingError

USER_ERRORS = (
    TdcrError,
    TrainingError,
    InvalidCommandError,
    PlantError,
    FileExistsError,
    FileNotFoundError,
    IsADirectoryError,
    PermissionError,
)
"""Exceptions that describe a problem with the user's input, data, files or plant, reported in
one line. Everything else is an internal error and shows its traceback."""


@click.group()
@click.version_option(__version__, prog_name="tdcr")
@click.option("--debug", is_flag=True, help="Show full tracebacks for errors (read by :func:`main`).")
def cli(debug: bool) -> None:
    """tdcr: take a tendon-driven continuum robot from no model to a learned controller.

    Stages: plant (twin + interface) → sysid → experts → control → envs → policies → sac →
    imitation, apg → experiments → report.
    """


plant.add_command(calibrate_command)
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
mpc.add_command(dagger)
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
    except Exception as error:
        if debug:
            raise
        click.echo(traceback.format_exc().rstrip(), err=True)
        click.echo(f"internal error ({type(error).__name__}): a bug in tdcr; please report it", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
