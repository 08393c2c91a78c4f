"""``tdcr bench ...``: the real bench over ROS 1 and its software-in-the-loop stand-in."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import click

from tdcr.clitools import config_option, seed_option
from tdcr.plant.factory import twin_config_from


@click.group()
def bench() -> None:
    """The bench over ROS 1 (topics: docs/bench.md)."""


@bench.command("serve-twin")
@config_option
@seed_option
@click.option("--namespace", default="/tdcr", show_default=True, help="Namespace of the bench's topics.")
@click.option("--master-uri", default=None, help="ROS master; default: $ROS_MASTER_URI.")
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="CSV of every published reading and the command in force (for checks).",
)
def serve_twin_command(config_path, seed, namespace, master_uri, log_path) -> None:
    """Serve the twin behind the bench's topics and service, in real time, until Ctrl-C or SIGTERM."""
    from tdcr.plant.bench_twin import serve_twin

    config = twin_config_from(config_path, seed, needs="serve-twin needs a twin config")
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())

    def ready(node) -> None:
        click.echo(f"serving the twin on {namespace} at {1 / node.period_s:g} Hz", err=True)

    serve_twin(config, stop, namespace, master_uri, log_path, on_ready=ready)
