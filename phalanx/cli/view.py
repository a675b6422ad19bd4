"""``phalanx view``: the cockpit in a browser, live (with the joystick given operator credentials) or replaying a recording."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import (
    PORT,
    PORT_OR_ANY,
    POSITIVE,
    DurationOpt,
    EndpointOpt,
    run_guarded,
    stop_after,
    stop_event,
)
from phalanx.errors import InputError


def view(
    recording: Annotated[
        Optional[Path], typer.Argument(help="Replay this MCAP recording instead of watching a live fleet.")
    ] = None,
    credentials: Annotated[
        Optional[Path],
        typer.Option(
            "--credentials",
            envvar="PHALANX_CREDENTIALS",
            help="The view's credentials file, <run dir>/credentials/view.json (live only).",
        ),
    ] = None,
    operator_credentials: Annotated[
        Optional[Path],
        typer.Option(help="The operator's credentials file: enables the joystick (without it the page is view only)."),
    ] = None,
    host: Annotated[
        str, typer.Option(help="Address the page is served on; beyond loopback the URL carries a per-run token.")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="HTTP port of the page (0 picks a free one)."), PORT_OR_ANY] = 8765,
    endpoint: EndpointOpt = None,
    scans: Annotated[
        bool, typer.Option(help="Also subscribe every robot's LIDAR scan (drawn when ticked in the page).")
    ] = True,
    rate: Annotated[float, typer.Option(help="Frames pushed to the page per second."), POSITIVE] = 20.0,
    foxglove: Annotated[
        bool,
        typer.Option(
            help="Also serve the Foxglove channels live (Foxglove app: open connection, ws://127.0.0.1:--foxglove-port)."
        ),
    ] = False,
    foxglove_port: Annotated[
        int, typer.Option(help="Port of the Foxglove WebSocket server with --foxglove (loopback)."), PORT
    ] = 8766,
    duration: DurationOpt = None,
) -> None:
    """Serve the cockpit in a browser: the fleet live (with a joystick given operator credentials), or a recording."""
    from phalanx.runtime.view import run_view  # start-up: each process loads only its own role's modules
    from phalanx.view.replay import run_replay  # start-up: only the view loads the cockpit

    def go():
        stop = stop_event("view")
        stop_after(stop, duration)

        def ready(url: str) -> None:
            typer.echo(f"view: open {url}", err=False)

        if recording is not None:
            if recording.is_dir():
                raise InputError(
                    f"{recording} is a directory; give the recording in it (e.g. {recording / 'run.mcap'})"
                )
            run_replay(recording, stop, host=host, port=port, rate_hz=rate, on_ready=ready)
            return
        if credentials is None:
            raise InputError(
                "--credentials is required for a live view: <run dir>/credentials/view.json "
                "(or give a recording to replay: phalanx view RUN.mcap)"
            )
        run_view(
            credentials,
            stop,
            operator_credentials=operator_credentials,
            host=host,
            port=port,
            endpoint=endpoint,
            scans=scans,
            rate_hz=rate,
            on_ready=ready,
            foxglove_port=foxglove_port if foxglove else None,
        )

    run_guarded(go)
