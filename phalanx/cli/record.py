"""``phalanx record``: everything of a running fleet recorded to MCAP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phalanx.cli.options import CredentialsOpt, DurationOpt, EndpointOpt, path_not_option, run_guarded


def record(
    out: Annotated[
        Path, typer.Option(help="MCAP file to write (same format as `phalanx sim`).", callback=path_not_option)
    ],
    credentials: CredentialsOpt,
    endpoint: EndpointOpt = None,
    scans: Annotated[bool, typer.Option(help="Record every LIDAR scan too (large files).")] = True,
    duration: DurationOpt = None,
) -> None:
    """Record everything of the fleet to MCAP until SIGINT/SIGTERM."""
    from phalanx.runtime.recorder import run_recorder  # start-up: each process loads only its own role's modules

    def go():
        run_recorder(
            credentials, out, endpoint=endpoint, duration_s=duration, include_scans=scans, connect_timeout_ms=10000
        )

    run_guarded(go)
