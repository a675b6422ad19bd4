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

import sys
import threading
from pathlib import Path
from typing import Annotated, NoReturn, Optional

import typer
import zenoh

from phalanx.errors import InputError
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.runtime.operator import app as operator_app
from phalanx.runtime.session import fleet_ros2_keys, parse_edge
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario

ScenarioArg = Annotated[
    Optional[Path],
    typer.Argument(help="Scenario TOML file (default: the paper's calibrated static square)."),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option(
        "--set",
        help="Override a scenario field, e.g. --set formation.robots=9 (repeatable; "
        "give every process of a run the same overrides).",
    ),
]
CredentialsOpt = Annotated[
    Path,
    typer.Option(
        "--credentials",
        envvar="PHALANX_CREDENTIALS",
        help="This process's own credentials file, <run dir>/credentials/<user>.json.",
    ),
]
EndpointOpt = Annotated[
    Optional[str],
    typer.Option(
        "--endpoint",
        help="Router endpoint to connect to instead of the one in the credentials "
        "file (e.g. tcp/router:7447 inside a container).",
    ),
]
DurationOpt = Annotated[
    Optional[float],
    typer.Option("--duration", help="Stop after this many seconds of wall time (default: run until SIGINT/SIGTERM)."),
]


def fail(message: str, code: int = 2) -> NoReturn:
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
    """Add ``router``, ``world``, ``agent``, ``operator``, ``record``, ``view`` and ``up`` to ``app``."""

    @app.command("router")
    def router_cmd(
        run_dir: Annotated[
            Optional[Path], typer.Option(help="Run directory (credentials, ACL); created if it has no run.json.")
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
        edges: Annotated[
            Optional[list[str]],
            typer.Option(
                "--edges",
                help="For a new run directory spread over hosts: an edge router and the robots whose agents connect to it, NAME=ID,ID (repeatable), e.g. --edges robots-a=1,2,3.",
            ),
        ] = None,
        edge: Annotated[
            Optional[str],
            typer.Option(help="Run as this edge router of the run (a host of agents) instead of the hub."),
        ] = None,
        connect: Annotated[
            Optional[list[str]],
            typer.Option(help="Edge router: the hub's endpoint, e.g. tcp/10.77.1.1:7447 (repeatable)."),
        ] = None,
        uplink_interface: Annotated[
            Optional[list[str]],
            typer.Option(
                help="Edge router: the network interface the hub is reached through (eth0); the uplink's ACL is matched by it."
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
            if config is not None:
                serve_router_config(config)
                return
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
                edges=dict(parse_edge(e) for e in edges or []),
                edge=edge,
                connect=connect,
                uplink_interfaces=uplink_interface,
                ros2=ros2,
            )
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
        snapshot: Annotated[
            Optional[Path], typer.Option(help="Write the world's state (time, positions) to this file every second.")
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
            stop, _ = _stop_event("world")
            _timer(stop, duration)
            serve_world(scn, credentials, stop, endpoint, snapshot=snapshot, resume=resume)

        _run_guarded(go)

    @app.command("agent")
    def agent_cmd(
        config: Annotated[
            Path,
            typer.Option(
                "--config",
                help="This robot's own configuration, "
                "<run dir>/agents/agent-K.json (written by `phalanx up` or `phalanx compose --setup`); "
                "the agent reads nothing else of the fleet.",
            ),
        ],
        credentials: CredentialsOpt,
        endpoint: EndpointOpt = None,
        duration: DurationOpt = None,
    ) -> None:
        """Run robot K: its own clock, its own scan only, the control law at 5 Hz, cmd/K + telemetry/K."""
        from phalanx.runtime.agent import (
            serve as serve_agent,  # start-up: each process loads only its own role's modules
        )
        from phalanx.runtime.plan import read_agent_config  # start-up: each process loads only its own role's modules

        def go():
            cfg = read_agent_config(config)
            stop, _ = _stop_event(f"agent {cfg.robot}")
            _timer(stop, duration)
            serve_agent(cfg, credentials, stop, endpoint)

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
        from phalanx.runtime.recorder import run_recorder  # start-up: each process loads only its own role's modules

        def go():
            run_recorder(
                credentials, out, endpoint=endpoint, duration_s=duration, include_scans=scans, connect_timeout_ms=10000
            )

        _run_guarded(go)

    @app.command("view")
    def view_cmd(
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
            typer.Option(
                help="The operator's credentials file: enables the joystick (without it the page is view only)."
            ),
        ] = None,
        host: Annotated[
            str, typer.Option(help="Address the page is served on; beyond loopback the URL carries a per-run token.")
        ] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="HTTP port of the page (0 picks a free one).")] = 8765,
        endpoint: EndpointOpt = None,
        scans: Annotated[
            bool, typer.Option(help="Also subscribe every robot's LIDAR scan (drawn when ticked in the page).")
        ] = True,
        rate: Annotated[float, typer.Option(help="Frames pushed to the page per second.")] = 20.0,
        foxglove: Annotated[
            bool,
            typer.Option(
                help="Also serve the Foxglove channels live (Foxglove app: open connection, ws://127.0.0.1:--foxglove-port)."
            ),
        ] = False,
        foxglove_port: Annotated[
            int, typer.Option(help="Port of the Foxglove WebSocket server with --foxglove (loopback).")
        ] = 8766,
        duration: DurationOpt = None,
    ) -> None:
        """Serve the cockpit in a browser: the fleet live (with a joystick given operator credentials), or a recording."""
        from phalanx.runtime.view import run_view  # start-up: each process loads only its own role's modules
        from phalanx.view.replay import run_replay  # start-up: only the view loads the cockpit

        def go():
            stop, _ = _stop_event("view")
            _timer(stop, duration)

            def ready(url: str) -> None:
                typer.echo(f"view: open {url}", err=False)

            if recording is not None:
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

        _run_guarded(go)

    @app.command("compose")
    def compose_cmd(
        scenario: ScenarioArg = None,
        agents: Annotated[
            Optional[int], typer.Option(help="Number of agents; more than 4 uses a rigid lattice of that many robots.")
        ] = None,
        set_: SetOpt = None,
        publish: Annotated[
            Optional[str],
            typer.Option(
                help="Publish the router's port on the host as [HOST:]PORT (default: not published; HOST defaults to 127.0.0.1)."
            ),
        ] = None,
        setup: Annotated[
            Optional[Path],
            typer.Option(
                help="Instead of printing the compose file, make the directory next to it ready: "
                "DIR/run (credentials, ACL, one agent config per robot) and DIR/out (the recording), owned by --owner."
            ),
        ] = None,
        owner: Annotated[
            str, typer.Option(help="UID:GID that owns what --setup writes (the image's user).")
        ] = "1000:1000",
        shell: Annotated[
            bool,
            typer.Option(
                "--shell",
                help="Render the local plan for docker/run-fleet.sh instead "
                "(with --setup DIR: a run directory DIR/run on 127.0.0.1:--port, the lines on stdout).",
            ),
        ] = False,
        port: Annotated[int, typer.Option(help="With --shell: the router's port on 127.0.0.1.")] = 7447,
        multihost: Annotated[
            bool,
            typer.Option(
                "--multihost",
                help="Two hosts in containers: world, recorder, operator and the hub router on "
                "network hub; the agents on network robots with their own edge router, linked to the hub.",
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

        _run_guarded(go)

    app.add_typer(operator_app, name="operator")

    @app.command("up")
    def up_cmd(
        scenario: ScenarioArg = None,
        agents: Annotated[
            Optional[int], typer.Option(help="Number of agents; more than 4 uses a rigid lattice of that many robots.")
        ] = None,
        duration: Annotated[
            Optional[float], typer.Option(help="Stop after this many seconds (default: the scenario's duration_s).")
        ] = None,
        record: Annotated[
            Optional[Path], typer.Option(help="MCAP recording to write (default: <run dir>/run.mcap).")
        ] = None,
        set_: SetOpt = None,
        port: Annotated[int, typer.Option(help="Router TCP port on 127.0.0.1.")] = 7447,
        run_dir: Annotated[
            Optional[Path], typer.Option(help="Run directory for credentials and logs (default: a new temp dir).")
        ] = None,
        status: Annotated[bool, typer.Option(help="Show the live status table.")] = True,
        report: Annotated[bool, typer.Option(help="Write and print the report at the end.")] = True,
        scans: Annotated[bool, typer.Option(help="Record every LIDAR scan (large files with many agents).")] = True,
        view: Annotated[
            bool,
            typer.Option(help="Also serve the cockpit (phalanx view, with the joystick) on 127.0.0.1:--view-port."),
        ] = False,
        view_port: Annotated[int, typer.Option(help="HTTP port of the cockpit with --view.")] = 8765,
        force: Annotated[
            bool, typer.Option(help="Reuse --run-dir if it holds an old run (its content is deleted).")
        ] = False,
        restart: Annotated[bool, typer.Option(help="Restart a process that dies (with backoff).")] = True,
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
                )
            )

        _run_guarded(go)
        if code:
            raise typer.Exit(code)
