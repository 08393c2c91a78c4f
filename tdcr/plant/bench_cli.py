"""``tdcr bench ...``: the real bench over ROS 1 or ROS 2 and its software-in-the-loop stand-in."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import click

from tdcr.clitools import config_option, seed_option
from tdcr.plant.bench_config import DOMAIN_IDS
from tdcr.plant.config import ConfigError
from tdcr.plant.factory import twin_config_from


@click.group()
def bench() -> None:
    """The bench over ROS 1 or ROS 2 (topics: docs/bench.md)."""


@bench.command("serve-twin")
@config_option
@seed_option
@click.option("--namespace", default="/tdcr", show_default=True, help="Namespace of the bench's topics.")
@click.option(
    "--ros",
    type=click.Choice(["1", "2"]),
    default="1",
    show_default=True,
    help="ROS version: 1 (a ROS master) or 2 (a DDS domain).",
)
@click.option("--master-uri", default=None, help="ROS 1: the master; default: $ROS_MASTER_URI.")
@click.option(
    "--domain-id",
    type=click.IntRange(DOMAIN_IDS.start, DOMAIN_IDS.stop - 1),
    default=None,
    help="ROS 2: the domain; default: $ROS_DOMAIN_ID, else 0.",
)
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="CSV of every published reading and the command in force (for checks).",
)
def serve_twin_command(config_path, seed, namespace, ros, master_uri, domain_id, log_path) -> None:
    """Serve the twin behind the bench's topics and service, in real time, until Ctrl-C or SIGTERM."""
    from tdcr.plant.bench_twin import serve_twin

    version = int(ros)
    if version == 1 and domain_id is not None:
        raise ConfigError("serve-twin: --domain-id is ROS 2's; give --ros 2, or --master-uri for ROS 1")
    if version == 2 and master_uri is not None:
        raise ConfigError("serve-twin: --master-uri is ROS 1's; give --ros 1, or --domain-id for ROS 2")
    config = twin_config_from(config_path, seed, needs="serve-twin needs a twin config")
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())

    def ready(node) -> None:
        click.echo(
            f"serving the twin on {namespace} over ROS {version} at {1 / node.period_s:g} Hz", err=True
        )

    connection = master_uri if version == 1 else domain_id
    serve_twin(config, stop, namespace, connection, log_path, on_ready=ready, ros=version)
