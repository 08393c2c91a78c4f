"""Shared pieces of the command line: output for people or JSON, options, output folders."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click


def flatten(payload: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested dict → (dotted key, value) rows for a human table."""
    rows: list[tuple[str, Any]] = []
    for key, value in payload.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += flatten(value, f"{name}.")
        else:
            rows.append((name, value))
    return rows


def format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 1e4 else f"{value:.4g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


def emit(payload: dict[str, Any], as_json: bool) -> None:
    """Print ``payload`` as one JSON object or as an aligned two-column table."""
    if as_json:
        click.echo(json.dumps(payload))
        return
    rows = flatten(payload)
    width = max((len(key) for key, _ in rows), default=0)
    for key, value in rows:
        click.echo(f"{key:<{width}}  {format_value(value)}")


def refuse_existing(folder: Path, force: bool, *markers: str) -> Path:
    """Refuse to overwrite a previous result (any of ``markers`` in ``folder``) without --force.

    Creates nothing: call it before the inputs are read, create the folder after."""
    folder = Path(folder)
    for marker in markers:
        if (folder / marker).exists() and not force:
            raise FileExistsError(
                f"{folder / marker} exists; choose another --out or pass --force to overwrite"
            )
    return folder


def prepare_output(folder: Path, force: bool, marker: str) -> Path:
    """Create ``folder``; refuse to overwrite a previous result (``marker``) without --force."""
    folder = refuse_existing(folder, force, marker)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def given(context: click.Context, name: str) -> bool:
    """Whether the user passed option ``name`` (on the command line or through the environment),
    as opposed to click filling in its default: only a given option overrides a config file."""
    source = context.get_parameter_source(name)
    return source not in (None, click.core.ParameterSource.DEFAULT)


EXISTING_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)
"""A file argument/option that must exist."""
OUT_DIR = click.Path(file_okay=False, path_type=Path)
"""An output folder (created when needed)."""


def out_option(default: str, help: str | None = None):
    """``--out DIR`` with a default under ``runs/``."""
    return click.option("--out", type=OUT_DIR, default=Path(default), show_default=True, help=help)


config_option = click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help='JSON of TwinConfig fields (any subset) or of a bench ({"kind": "bench", ...}); default: the twin.',
)
seed_option = click.option("--seed", type=int, default=None, help="Override the config's seed.")
json_option = click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
force_option = click.option("--force", is_flag=True, help="Overwrite results already in --out.")
executor_option = click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="Parallel jobs (a study's trials, a calibration's twin runs) in a local process pool, or on Ray.",
)
workers_option = click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Parallel jobs (default: the cores there are).",
)
