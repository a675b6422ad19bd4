"""The root of the ``phalanx`` command: the typer app every verb is added to, the options
before any verb (``-q``, ``-v``, ``--log-level``, ``--version``) and the one logging setup:
results go to stdout, log lines to stderr."""

from __future__ import annotations

import logging
import sys
from importlib.metadata import version as package_version
from typing import Annotated, Optional

import typer

from phalanx import LOG_FORMAT
from phalanx.cli.options import fail

LOG_LEVELS = ("debug", "info", "warning", "error")

app = typer.Typer(
    name="phalanx",
    help="Fully distributed multi-robot formation control with online sensor self-calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def setup_logging(level: str = "info") -> None:
    """Stable one-line log records on stderr, once per process; Zenoh's own at WARNING."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT, stream=sys.stderr, force=True)
    logging.getLogger("zenoh").setLevel(logging.WARNING)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"phalanx {package_version('phalanx')}")
        raise typer.Exit()


@app.callback()
def _global_options(
    quiet: Annotated[bool, typer.Option("-q", "--quiet", help="Log warnings and errors only.")] = False,
    verbose: Annotated[bool, typer.Option("-v", "--verbose", help="Log debug lines too.")] = False,
    log_level: Annotated[
        Optional[str],
        typer.Option("--log-level", help=f"Log level: {', '.join(LOG_LEVELS)} (default info; overrides -q and -v)."),
    ] = None,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    level = "warning" if quiet else "debug" if verbose else "info"
    if log_level is not None:
        if log_level.lower() not in LOG_LEVELS:
            fail(f"--log-level {log_level!r}: choose one of {', '.join(LOG_LEVELS)}")
        level = log_level.lower()
    setup_logging(level)
