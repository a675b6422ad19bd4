"""Command-line verbs of the distributed runtime, registered on the main typer app.

Every verb is a thin shell: it resolves its inputs, installs SIGINT/SIGTERM handlers that set a
stop event, and drives a library function. Library code raises
:class:`phalanx.errors.InputError`; only these shells turn it into exit status 2 (the message,
no traceback). A process that cannot reach its router exits with status 1.

Each process is given the path of its *own* credentials file (``--credentials``, or the
``PHALANX_CREDENTIALS`` environment variable), written by the launcher or ``phalanx router``
into the run directory.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Annotated, Optional

import typer
import zenoh

from phalanx.errors import InputError
from phalanx.runtime.agent import serve as serve_agent
from phalanx.runtime.launcher import LaunchOptions, up
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.runtime.operator import app as operator_app
from phalanx.runtime.recorder import run_recorder
from phalanx.runtime.router import router_main, serve_router_config
from phalanx.runtime.world import serve as serve_world
from phalanx.scenario import Scenario, agent_config, load_scenario

ScenarioArg = Annotated[
    Optional[Path],
    typer.Argument(help="Scenario TOML file (default: the paper's calibrated static square)."),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a scenario field, e.g. --set formation.robots=9 (repeatable; "
                 "give every process of a run the same overrides)."),
]
CredentialsOpt = Annotated[
    Path,
    typer.Option("--credentials", envvar="PHALANX_CREDENTIALS",
                 help="This process's own credentials file, <run dir>/credentials/<user>.json."),
]
EndpointOpt = Annotated[
    Optional[str],
    typer.Option("--endpoint", help="Router endpoint to connect to instead of the one in the credentials "
                 "file (e.g. tcp/router:7447 inside a container)."),
]
DurationOpt = Annotated[
    Optional[float],
    typer.Option("--duration", help="Stop after this many seconds of wall time (default: run until SIGINT/SIGTERM)."),
]

def fail(message: str, code: int = 2) -> None:
    """Print an error and exit with ``code`` (2: bad input), no traceback."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def load(scenario: Path | None, overrides: list[str] | None) -> Scenario:
    """The resolved scenario (the paper's square when no path is given)."""
    return load_scenario(scenario, list(overrides or []))


def _stop_event(role: str) -> tuple[threading.Event, dict]:
    stop = threading.Event()
    return stop, install_stop_signals(stop, role)


def _timer(stop: threading.Event, duration: float | None) -> None:
    if duration is not None:
        if duration <= 0:
            raise InputError(f"--duration {duration!r} must be greater than zero seconds")
        t = threading.Timer(duration, stop.set)
        t.daemon = True
        t.start()


def _run_guarded(fn) -> None:
    """Run ``fn()``; InputError -> exit 2, a router that cannot be reached -> exit 1."""

    try:
        fn()
    except InputError as exc:
        fail(str(exc))
    except zenoh.ZError as exc:
        fail(f"cannot open a Zenoh session ({exc}); is the router running and are the credentials this run's?", 1)


def register(app: typer.Typer) -> None:
    """Add ``router``, ``world``, ``agent``, ``operator``, ``record`` and ``up`` to ``app``."""

    @app.command("router")
    def router_cmd(
        run_dir: Annotated[Optional[Path], typer.Option(help="Run directory (credentials, ACL); created if it has no run.json.")] = None,
        print_config: Annotated[bool, typer.Option(help="Print the router's json5 config (for zenohd -c) and exit.")] = False,
        scenario: Annotated[Optional[Path], typer.Option(help="Scenario whose fleet and robots a new run directory is made for.")] = None,
        set_: SetOpt = None,
        endpoint: Annotated[str, typer.Option(help="Endpoint a new run directory's clients connect to (loopback).")] = "tcp/127.0.0.1:7447",
        listen: Annotated[Optional[str], typer.Option(help="Listen here instead (e.g. tcp/0.0.0.0:7447 in a container).")] = None,
        duration: DurationOpt = None,
        config: Annotated[Optional[Path], typer.Option(help="Serve a router from this json5 file as it is (as `zenohd -c FILE` would).")] = None,
    ) -> None:
        """Run the Zenoh router of a run: loopback, scouting off, usrpwd, ACL generated from the fleet."""

        def go():
            if config is not None:
                serve_router_config(config)
                return
            fleet, robots = "paper", [1, 2, 3, 4]
            if scenario is not None or set_:
                scn = load(scenario, set_)
                fleet, robots = scn.fleet, [r.id for r in scn.robots]
            code = router_main(run_dir, print_config, fleet=fleet, robots=robots, endpoint=endpoint,
                               listen=listen, duration_s=duration)
            if code:
                raise typer.Exit(code)

        _run_guarded(go)

    @app.command("world")
    def world_cmd(
        credentials: CredentialsOpt,
        scenario: ScenarioArg = None,
        set_: SetOpt = None,
        endpoint: EndpointOpt = None,
        duration: DurationOpt = None,
        snapshot: Annotated[Optional[Path], typer.Option(help="Write the world's state (time, positions) to this file every second.")] = None,
        resume: Annotated[Optional[Path], typer.Option(help="Resume from a snapshot file (--snapshot) instead of the scenario's start.")] = None,
    ) -> None:
        """Run the world model in real time: physics, each robot's LIDAR, scans on scan/K, truth."""

        def go():
            scn = load(scenario, set_)
            stop, _ = _stop_event("world")
            _timer(stop, duration)
            serve_world(scn, credentials, stop, endpoint, snapshot=snapshot, resume=resume)

        _run_guarded(go)

    @app.command("agent")
    def agent_cmd(
        robot: Annotated[int, typer.Option("--id", help="This robot's id (1..n).")],
        credentials: CredentialsOpt,
        scenario: ScenarioArg = None,
        set_: SetOpt = None,
        endpoint: EndpointOpt = None,
        duration: DurationOpt = None,
    ) -> None:
        """Run robot K: its own clock, its own scan only, the control law at 5 Hz, cmd/K + telemetry/K."""

        def go():
            config = agent_config(load(scenario, set_), robot)
            stop, _ = _stop_event(f"agent {robot}")
            _timer(stop, duration)
            serve_agent(config, credentials, stop, endpoint)

        _run_guarded(go)

    @app.command("record")
    def record_cmd(
        out: Annotated[Path, typer.Option(help="MCAP file to write (same format as `phalanx sim`).")],
        credentials: CredentialsOpt,
        endpoint: EndpointOpt = None,
        scans: Annotated[bool, typer.Option(help="Record every LIDAR scan too (large files).")] = True,
        duration: DurationOpt = None,
    ) -> None:
        """Record everything of the fleet to MCAP until SIGINT/SIGTERM."""

        def go():
            run_recorder(credentials, out, endpoint=endpoint, duration_s=duration, include_scans=scans,
                         connect_timeout_ms=10000)

        _run_guarded(go)

    app.add_typer(operator_app, name="operator")

    @app.command("up")
    def up_cmd(
        scenario: ScenarioArg = None,
        agents: Annotated[Optional[int], typer.Option(help="Number of agents; more than 4 uses a rigid lattice of that many robots.")] = None,
        duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds (default: the scenario's duration_s).")] = None,
        record: Annotated[Optional[Path], typer.Option(help="MCAP recording to write (default: <run dir>/run.mcap).")] = None,
        set_: SetOpt = None,
        port: Annotated[int, typer.Option(help="Router TCP port on 127.0.0.1.")] = 7447,
        run_dir: Annotated[Optional[Path], typer.Option(help="Run directory for credentials and logs (default: a new temp dir).")] = None,
        status: Annotated[bool, typer.Option(help="Show the live status table.")] = True,
        report: Annotated[bool, typer.Option(help="Write and print the report at the end.")] = True,
        scans: Annotated[bool, typer.Option(help="Record every LIDAR scan (large files with many agents).")] = True,
        force: Annotated[bool, typer.Option(help="Reuse --run-dir if it holds an old run (its content is deleted).")] = False,
        restart: Annotated[bool, typer.Option(help="Restart a process that dies (with backoff).")] = True,
    ) -> None:
        """Start the router, world, operator, recorder and N agents as separate processes; stop them cleanly."""

        code = 0

        def go():
            nonlocal code
            code = up(LaunchOptions(scenario=scenario, agents=agents, duration_s=duration, record=record,
                                    overrides=list(set_ or []), port=port, run_dir=run_dir, status=status,
                                    report=report, include_scans=scans, force=force, restart=restart))

        _run_guarded(go)
        if code:
            raise typer.Exit(code)
