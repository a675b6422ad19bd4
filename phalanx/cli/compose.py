"""``phalanx compose``: the fleet plan rendered as a Compose file (one container per process), or its run directory set up."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import PORT, Range, ScenarioArg, SetOpt, run_guarded
from phalanx.errors import InputError


def compose(
    scenario: ScenarioArg = None,
    agents: Annotated[
        Optional[int],
        typer.Option(help="Number of agents; more than 4 uses a rigid lattice of that many robots."),
        Range(ge=2),
    ] = None,
    set_: SetOpt = None,
    publish: Annotated[
        Optional[str],
        typer.Option(
            help="Publish the router's port on the host as \\[HOST:]PORT (default: not published; HOST defaults to 127.0.0.1)."
        ),
    ] = None,
    setup: Annotated[
        Optional[Path],
        typer.Option(
            help="Instead of printing the compose file, make the directory next to it ready: "
            "DIR/run (credentials, ACL, one agent config per robot) and DIR/out (the recording), owned by --owner."
        ),
    ] = None,
    owner: Annotated[str, typer.Option(help="UID:GID that owns what --setup writes (the image's user).")] = "1000:1000",
    shell: Annotated[
        bool,
        typer.Option(
            "--shell",
            help="Render the local plan for docker/run-fleet.sh instead "
            "(with --setup DIR: a run directory DIR/run on 127.0.0.1:--port, the lines on stdout).",
        ),
    ] = False,
    port: Annotated[int, typer.Option(help="With --shell: the router's port on 127.0.0.1."), PORT] = 7447,
    multihost: Annotated[
        bool,
        typer.Option(
            "--multihost",
            help="Two hosts in containers: world, recorder, operator and the hub router on "
            "network hub; the agents on network robots with their own site router, linked to the hub.",
        ),
    ] = False,
) -> None:
    """Print a Compose file for the fleet (one container per process), or --setup its run directory."""
    from phalanx.runtime.compose import compose_for, setup_compose_dir, shell_for  # start-up: only for compose

    def go():
        sets = list(set_ or [])
        if shell:
            if setup is None:
                raise InputError("--shell needs --setup DIR (the run directory the lines refer to)")
            setup_compose_dir(scenario, sets, agents, setup, target="local", port=port)
            sys.stdout.write(shell_for(scenario, sets, agents, setup, port))
        elif setup is not None:
            done = setup_compose_dir(scenario, sets, agents, setup, owner, multihost=multihost)
            typer.echo(f"setup: {done} ready")
        else:
            sys.stdout.write(compose_for(scenario, sets, agents, publish=publish, multihost=multihost))

    run_guarded(go)
