"""``phalanx world``: the world model in real time (physics, each robot's LIDAR, scans on scan/K, truth)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import (
    CredentialsOpt,
    DurationOpt,
    EndpointOpt,
    ScenarioArg,
    SetOpt,
    load,
    path_not_option,
    run_guarded,
    stop_after,
    stop_event,
)


def world(
    credentials: CredentialsOpt,
    scenario: ScenarioArg = None,
    set_: SetOpt = None,
    endpoint: EndpointOpt = None,
    duration: DurationOpt = None,
    snapshot: Annotated[
        Optional[Path],
        typer.Option(
            help="Write the world's state (time, positions) to this file every second.", callback=path_not_option
        ),
    ] = None,
    resume: Annotated[
        Optional[Path],
        typer.Option(help="Resume from a snapshot file (--snapshot) instead of the scenario's start."),
    ] = None,
) -> None:
    """Run the world model in real time: physics, each robot's LIDAR, scans on scan/K, truth."""
    from phalanx.runtime.world import (
        serve as serve_world,  # start-up: each process loads only its own role's modules
    )

    def go():
        scn = load(scenario, set_)
        stop = stop_event("world")
        stop_after(stop, duration)
        serve_world(scn, credentials, stop, endpoint, snapshot=snapshot, resume=resume)

    run_guarded(go)
