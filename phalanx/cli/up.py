"""``phalanx up``: the whole fleet as separate processes (router, world, operator keeper, recorder, N agents), supervised, with a verdict."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import PORT, POSITIVE, AgentsOpt, ScenarioArg, SetOpt, path_not_option, run_guarded


def up(
    scenario: ScenarioArg = None,
    agents: AgentsOpt = None,
    duration: Annotated[
        Optional[float],
        typer.Option(help="Stop after this many seconds (default: the scenario's duration_s)."),
        POSITIVE,
    ] = None,
    record: Annotated[
        Optional[Path],
        typer.Option(help="MCAP recording to write (default: <run dir>/run.mcap).", callback=path_not_option),
    ] = None,
    set_: SetOpt = None,
    port: Annotated[int, typer.Option(help="Router TCP port on 127.0.0.1."), PORT] = 7447,
    run_dir: Annotated[
        Optional[Path],
        typer.Option(
            help="Run directory for credentials and logs (default: a new temp dir).", callback=path_not_option
        ),
    ] = None,
    status: Annotated[bool, typer.Option(help="Show the live status table.")] = True,
    report: Annotated[bool, typer.Option(help="Write and print the report at the end.")] = True,
    scans: Annotated[bool, typer.Option(help="Record every LIDAR scan (large files with many agents).")] = True,
    view: Annotated[
        bool,
        typer.Option(help="Also serve the cockpit (phalanx view, with the joystick) on 127.0.0.1:--view-port."),
    ] = False,
    view_port: Annotated[int, typer.Option(help="HTTP port of the cockpit with --view."), PORT] = 8765,
    force: Annotated[
        bool, typer.Option(help="Reuse --run-dir if it holds an old run (its content is deleted).")
    ] = False,
    restart: Annotated[bool, typer.Option(help="Restart a process that dies (with backoff).")] = True,
    fork_agents: Annotated[
        bool,
        typer.Option(
            help="Fork each agent from one pre-imported template process (fast start-up, shared pages; "
            "still one OS process per robot); --no-fork-agents starts each as its own interpreter."
        ),
    ] = True,
) -> None:
    """Start the router, world, operator, recorder and N agents as separate processes; stop them cleanly."""
    from phalanx.runtime.launcher import (  # start-up: each process loads only its own role's modules
        LaunchOptions,
        up,
    )

    code = 0

    def go():
        nonlocal code
        code = up(
            LaunchOptions(
                scenario=scenario,
                agents=agents,
                duration_s=duration,
                record=record,
                overrides=list(set_ or []),
                port=port,
                run_dir=run_dir,
                status=status,
                report=report,
                include_scans=scans,
                view_port=view_port if view else None,
                force=force,
                restart=restart,
                fork_agents=fork_agents,
            )
        )

    run_guarded(go)
    if code:
        raise typer.Exit(code)
