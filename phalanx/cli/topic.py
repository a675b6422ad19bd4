"""``phalanx topic list | echo KEY | hz KEY``: a running fleet's traffic, read with the monitor's
read-only credentials (:mod:`phalanx.runtime.topic`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import EndpointOpt, run_guarded, stop_event

app = typer.Typer(
    help="Read a running fleet's topics as the read-only monitor: telemetry, operator commands, the fleet's shape.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

MonitorCredentialsOpt = Annotated[
    Path,
    typer.Option(
        "--credentials",
        envvar="PHALANX_CREDENTIALS",
        help="The monitor's credentials file, <run dir>/credentials/monitor.json.",
    ),
]
KeyArg = Annotated[
    str,
    typer.Argument(help="A key of the fleet, full or short: telemetry/2, telemetry/*, op/*, world/shape."),
]
ListenOpt = Annotated[
    Optional[float],
    typer.Option("--duration", help="Stop after this many seconds (list: default 2; echo, hz: until Ctrl-C)."),
]


def _run(verb: str, credentials: Path, key: str | None, endpoint: str | None, duration: float | None, count=None):
    from phalanx.runtime.topic import run_topic  # start-up: each process loads only its own role's modules

    stop = stop_event("topic")
    run_guarded(
        lambda: run_topic(
            verb, credentials, stop, key=key, endpoint=endpoint, duration_s=duration, count=count, out=typer.echo
        )
    )


@app.command("list")
def list_(credentials: MonitorCredentialsOpt, endpoint: EndpointOpt = None, duration: ListenOpt = None) -> None:
    """Every key heard within --duration: its message type, count and rate."""
    _run("list", credentials, None, endpoint, duration)


@app.command()
def echo(
    key: KeyArg,
    credentials: MonitorCredentialsOpt,
    endpoint: EndpointOpt = None,
    duration: ListenOpt = None,
    count: Annotated[Optional[int], typer.Option("--count", help="Stop after this many messages.")] = None,
) -> None:
    """Each message on KEY as one JSON line (float32 arrays as numbers, as a recording holds them)."""
    _run("echo", credentials, key, endpoint, duration, count)


@app.command()
def hz(
    key: KeyArg, credentials: MonitorCredentialsOpt, endpoint: EndpointOpt = None, duration: ListenOpt = None
) -> None:
    """The rate of every key KEY matches, once a second (over the last 5 s)."""
    _run("hz", credentials, key, endpoint, duration)
