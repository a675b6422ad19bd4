"""``phalanx router``: the Zenoh router of a run (loopback, scouting off, usrpwd, the ACL from the fleet), or its config for ``zenohd``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import DurationOpt, SetOpt, load, path_not_option, run_guarded
from phalanx.errors import InputError
from phalanx.runtime.session import parse_site


def router(
    run_dir: Annotated[
        Optional[Path],
        typer.Option(help="Run directory (credentials, ACL); created if it has no run.json.", callback=path_not_option),
    ] = None,
    print_config: Annotated[
        bool, typer.Option(help="Print the router's json5 config (for zenohd -c) and exit.")
    ] = False,
    scenario: Annotated[
        Optional[Path], typer.Option(help="Scenario whose fleet and robots a new run directory is made for.")
    ] = None,
    set_: SetOpt = None,
    endpoint: Annotated[
        str, typer.Option(help="Endpoint a new run directory's clients connect to (loopback).")
    ] = "tcp/127.0.0.1:7447",
    listen: Annotated[
        Optional[list[str]],
        typer.Option(
            help="Listen here instead (e.g. tcp/0.0.0.0:7447 in a container; repeatable: the hub listens on each host link)."
        ),
    ] = None,
    duration: DurationOpt = None,
    sites: Annotated[
        Optional[list[str]],
        typer.Option(
            "--sites",
            help="For a new run directory spread over hosts: a site router and the robots whose agents connect to it, NAME=ID,ID (repeatable), e.g. --sites robots-a=1,2,3.",
        ),
    ] = None,
    site: Annotated[
        Optional[str],
        typer.Option(help="Run as this site router of the run (a host of agents) instead of the hub."),
    ] = None,
    old_sites: Annotated[
        Optional[list[str]], typer.Option("--edges", hidden=True, help="The old name of --sites.")
    ] = None,
    old_site: Annotated[Optional[str], typer.Option("--edge", hidden=True, help="The old name of --site.")] = None,
    connect: Annotated[
        Optional[list[str]],
        typer.Option(help="Site router: the hub's endpoint, e.g. tcp/10.77.1.1:7447 (repeatable)."),
    ] = None,
    uplink_interface: Annotated[
        Optional[list[str]],
        typer.Option(
            help="Site router: the network interface the hub is reached through (eth0); the uplink's ACL is matched by it."
        ),
    ] = None,
    config: Annotated[
        Optional[Path],
        typer.Option(help="Serve a router from this json5 file as it is (as `zenohd -c FILE` would)."),
    ] = None,
) -> None:
    """Run the Zenoh router of a run: loopback, scouting off, usrpwd, ACL generated from the fleet."""
    from phalanx.runtime.router import (  # start-up: each process loads only its own role's modules
        router_main,
        serve_router_config,
    )

    def go():
        if old_site is not None and site is not None and old_site != site:
            raise InputError(f"--edge {old_site!r} and --site {site!r}: give --site only (--edge is its old name)")
        if config is not None:
            serve_router_config(config)
            return
        from phalanx.runtime.session import fleet_ros2_keys  # start-up: with the router's own modules

        fleet, robots, ros2 = "paper", [1, 2, 3, 4], {}
        if scenario is not None or set_:
            scn = load(scenario, set_)
            fleet, robots, ros2 = scn.fleet, [r.id for r in scn.robots], fleet_ros2_keys(scn)
        code = router_main(
            run_dir,
            print_config,
            fleet=fleet,
            robots=robots,
            endpoint=endpoint,
            listen=listen or None,
            duration_s=duration,
            sites=dict(parse_site(e) for e in [*(sites or []), *(old_sites or [])]),
            site=site if site is not None else old_site,
            connect=connect,
            uplink_interfaces=uplink_interface,
            ros2=ros2,
        )
        if code:
            raise typer.Exit(code)

    run_guarded(go)
