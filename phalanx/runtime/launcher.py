"""``phalanx up``: a whole run as separate OS processes, one command.

:class:`Fleet` runs the ``local`` :class:`phalanx.runtime.plan.FleetPlan` of the run: in
the plan's order, the router (waited for until it listens), the recorder, the world, the
operator's keeper (``phalanx operator serve``, playing the scenario's script) and N agents,
each ``phalanx <role> ...`` started with :mod:`subprocess` (this process never forks after a
Zenoh session is open: its own monitoring session opens only once every child is running).
Each child gets the path of its own credentials file in the run directory and writes its log
to ``<run dir>/logs/<name>.log``; agent K gets its own ``<run dir>/agents/agent-K.json``
(:class:`phalanx.scenario.agent_config.AgentConfig`, 0600) and never the scenario.

:func:`up` adds supervision (a dead child is restarted with backoff, children die with the
launcher: :mod:`phalanx.runtime.supervisor`), the live status table and its health verdict
(:mod:`phalanx.runtime.status`), a clean stop on SIGINT/SIGTERM or at the end of the duration
(SIGINT, then SIGTERM, then SIGKILL, each bounded), the report from the recording, and the exit
status: 0 only if the verdict is healthy and every process exited cleanly at the stop.

Log lines (stable, greppable)::

    up run dir /tmp/phalanx-paper-... fleet=paper robots=4 port=7447
    up started name=agent-3 pid=12345
    up operator commands: phalanx operator --scenario ... --credentials ... translate 0.1 0 (...)
    up status t=10.0 alive=8/8 ticks=200 worst_edge_error_mm=3.1
    up died name=agent-2 rc=-9
    up restarted name=agent-2 pid=12399 restarts=1
    up stopped name=world rc=0 how=SIGINT
    up verdict healthy
    up done exit=0 died=1 unclean=0 restarts=1 (agent-2:1) healthy=yes
"""

from __future__ import annotations

import logging
import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console
from rich.live import Live

from phalanx import roles
from phalanx.analysis.report import compute_report, format_report, report_to_json
from phalanx.errors import InputError
from phalanx.recording import read_recording
from phalanx.runtime.fleets import Registration
from phalanx.runtime.logins import UNIDENTIFIED, SessionCensus
from phalanx.runtime.plan import build_plan, write_agent_configs
from phalanx.runtime.session import create_run_dir, fleet_ros2_keys, open_client
from phalanx.runtime.status import FleetStatus, verdict, write_summary
from phalanx.runtime.supervisor import PARENT_ENV, ReconnectWatch, Supervisor, fleet_size_overrides, prepare_run_dir
from phalanx.scenario.examples import find_scenario
from phalanx.scenario.load import load_scenario, write_resolved
from phalanx.scenario.schema import Scenario

log = logging.getLogger("phalanx.up")

RESOLVED_FILE = "scenario.resolved.json"
"""``<run dir>/scenario.resolved.json``: the run's scenario, resolved once by ``up``."""

COMMAND = [sys.executable, "-m", "phalanx"]
"""How a child process is started: the one ``phalanx`` command line of this interpreter."""


@dataclass
class LaunchOptions:
    """What ``phalanx up`` was asked for. ``duration_s`` [s] of wall time (None: the scenario's)."""

    scenario: Path | None = None
    agents: int | None = None
    duration_s: float | None = None
    record: Path | None = None
    overrides: list[str] = field(default_factory=list)
    port: int = 7447
    run_dir: Path | None = None
    status: bool = True
    report: bool = True
    include_scans: bool = True
    extra_agent_args: list[str] = field(default_factory=list)
    stop_timeout_s: float = 5.0
    view_port: int | None = None  # `phalanx up --view`: serve the cockpit on this loopback port
    force: bool = False
    restart: bool = True


def resolve_fleet(scenario_path: Path | None, overrides: list[str], agents: int | None) -> tuple[list[str], Scenario]:
    """The scenario of a run, resolved once, and the overrides that make it: with ``--agents N``
    the scenario's own shape when it has N robots, otherwise the rigid lattice of N robots (the
    triangle for 3)."""
    out = list(overrides)
    if agents is not None and agents < 3:
        raise InputError(f"--agents {agents}: a rigid formation in the plane needs at least 3 robots")
    scn = load_scenario(scenario_path, out)
    if agents is None or scn.n == agents:
        return out, scn
    return fleet_size_overrides(find_scenario(scenario_path), out, agents)


def fleet_overrides(scenario_path: Path | None, overrides: list[str], agents: int | None) -> list[str]:
    """The overrides of :func:`resolve_fleet`."""
    return resolve_fleet(scenario_path, overrides, agents)[0]


@dataclass
class Child:
    """One child process of the run."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    died: bool = False
    stopped: bool = False
    stop_how: str = ""

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.returncode


def wait_for_port(host: str, port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    """Wait until ``host:port`` accepts TCP connections (the router is up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise InputError(
                f"the router exited with status {proc.returncode} before listening on {host}:{port}; "
                "see its log in the run directory"
            )
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise InputError(f"the router did not listen on {host}:{port} within {timeout_s:g} s; is the port taken?")


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a listener could bind ``host:port`` now (SO_REUSEADDR, as the router binds: a
    port whose last connections are in TIME_WAIT is free)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


class Fleet:
    """The processes of one run. ``start()`` them, ``stop()`` them; a context manager too.

    ``scenario`` is resolved once (by the caller, or here) and written to
    ``<run dir>/scenario.resolved.json``, which the world and the keeper read as it is: no process
    of the run resolves the scenario again.
    """

    def __init__(
        self,
        scenario_path: Path | None,
        overrides: list[str],
        *,
        port: int = 7447,
        run_dir: Path | None = None,
        record: Path | None = None,
        include_scans: bool = True,
        play_script: bool = True,
        agents: list[int] | None = None,
        extra_agent_args: list[str] | None = None,
        stop_timeout_s: float = 5.0,
        router_config: Path | None = None,
        force: bool = False,
        restart: bool = True,
        scenario: Scenario | None = None,
    ):
        self.scenario_path = find_scenario(scenario_path).resolve()
        self.overrides = list(overrides)
        self.scenario = load_scenario(self.scenario_path, self.overrides) if scenario is None else scenario
        if self.scenario.port.kind == "serial":
            raise InputError(
                'port.kind: "serial" drives a real RPLIDAR and motor controller, one robot per computer; '
                "phalanx up runs every agent on this host: run `phalanx agent` on each robot (docs/ROBOTS.md), "
                'or use port.kind = "world" or "ros2" here'
            )
        self.robots = [r.id for r in self.scenario.robots]
        self.agent_ids = list(self.robots if agents is None else agents)
        self.port = int(port)
        if not port_free(self.port):
            raise InputError(f"port {self.port} on 127.0.0.1 is in use; pass --port with a free one")
        self.run = create_run_dir(
            self.scenario.fleet,
            self.robots,
            f"tcp/127.0.0.1:{self.port}",
            path=prepare_run_dir(run_dir, force),
            ros2=fleet_ros2_keys(self.scenario),
        )
        self.logs = self.run.path / "logs"
        self.logs.mkdir(mode=0o700, exist_ok=True)
        self.record = Path(record) if record is not None else self.run.path / "run.mcap"
        self.include_scans = include_scans
        self.play_script = play_script
        self.extra_agent_args = list(extra_agent_args or [])
        self.stop_timeout_s = stop_timeout_s
        self.router_config = router_config
        self.snapshot_path = self.run.path / "world.snapshot.json"
        self.keeper_state_path = self.run.path / "operator.state.json"
        self.agent_configs = write_agent_configs(self.scenario, self.run.path, self.agent_ids)
        self.resolved = write_resolved(self.scenario, self.run.path / RESOLVED_FILE)
        self.plan = build_plan(
            self.scenario,
            str(self.scenario_path),
            self.overrides,
            target="local",
            run_dir=self.run.path,
            port=self.port,
            record=self.record,
            include_scans=include_scans,
            play_script=play_script,
            agents=self.agent_ids,
            extra_agent_args=self.extra_agent_args,
            restart=restart,
            resolved=str(self.resolved),
        )
        self.children: dict[str, Child] = {}
        self.died: list[Child] = []
        self.stopping = False

    # ------------------------------------------------------------ argv

    def _sets(self) -> list[str]:
        out = []
        for s in self.overrides:
            out += ["--set", s]
        return out

    def creds(self, user: str) -> str:
        return str(self.run.credentials_file(user))

    def argv(self, name: str) -> list[str]:
        """The command line that starts process ``name``: the plan's ``phalanx <role> ...`` with
        this interpreter (``python -m phalanx``), so the children run the code this process runs."""
        if name == "router" and self.router_config is not None:
            return [*COMMAND, "router", "--config", str(self.router_config)]
        return [*COMMAND, *self.plan.process(name).argv[1:]]

    def operator_cli_prefix(self) -> list[str]:
        """``phalanx operator`` with this run's resolved scenario and operator credentials (the
        keeper runs its ``serve`` verb; a user at another terminal its other verbs)."""
        return ["phalanx", "operator", "--scenario", str(self.resolved), "--credentials", self.creds("operator")]

    def view_argv(self, port: int) -> list[str]:
        """``phalanx view`` of this run, with the operator's credentials (the joystick)."""
        return [
            *COMMAND,
            "view",
            "--credentials",
            self.creds("view"),
            "--operator-credentials",
            self.creds("operator"),
            "--port",
            str(port),
        ]

    # ------------------------------------------------------------ lifecycle

    def spawn(self, name: str, argv: list[str]) -> Child:
        """Start one child (replacing a stopped one of the same name)."""
        child = Child(name, argv, self.logs / f"{name}.log")
        fh = open(child.log_path, "ab")
        try:
            env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())})
            env.pop("PHALANX_CREDENTIALS", None)
            child.proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True
            )
        finally:
            fh.close()
        child.started_at = time.monotonic()
        self.children[name] = child
        log.info("up started name=%s pid=%d", name, child.pid)
        return child

    def start(self, router_timeout_s: float = 15.0) -> Fleet:
        log.info(
            "up run dir %s fleet=%s robots=%d port=%d", self.run.path, self.scenario.fleet, len(self.robots), self.port
        )
        needed = {d for p in self.plan.processes for d in p.depends_on}
        for p in self.plan.processes:
            child = self.spawn(p.name, self.argv(p.name))
            if p.name in needed:
                if p.role != "router":
                    raise InputError(f"plan: {p.name} is a dependency, but up waits only for the router")
                wait_for_port("127.0.0.1", self.port, router_timeout_s, child.proc)
        log.info(
            "up operator commands: %s translate 0.1 0 (or rotate, scale, stop, status, drive)",
            shlex.join(self.operator_cli_prefix()),
        )
        return self

    def check(self) -> list[Child]:
        """Children that exited on their own since the last check (logged once as died)."""
        newly: list[Child] = []
        if self.stopping:
            return newly
        for c in self.children.values():
            if not c.died and not c.stopped and c.proc is not None and c.proc.poll() is not None:
                c.died = True
                self.died.append(c)
                newly.append(c)
                log.warning("up died name=%s rc=%s", c.name, c.returncode)
        return newly

    def stop_child(self, child: Child, timeout_s: float | None = None) -> None:
        self.stop_group([child], timeout_s)

    def restart(self, name: str) -> Child:
        """Stop child ``name`` (SIGINT, bounded) and start it again with the same command."""
        old = self.children[name]
        self.stop_child(old)
        return self.spawn(name, old.argv)

    def stop_group(self, group: list[Child], timeout_s: float | None = None) -> None:
        """SIGINT every child of ``group``, then SIGTERM, then SIGKILL, each bounded."""
        timeout_s = self.stop_timeout_s if timeout_s is None else timeout_s
        live = [c for c in group if c.alive()]
        for how, sig, wait in (
            ("SIGINT", signal.SIGINT, timeout_s),
            ("SIGTERM", signal.SIGTERM, 2.0),
            ("SIGKILL", signal.SIGKILL, 2.0),
        ):
            for c in live:
                try:
                    c.proc.send_signal(sig)  # type: ignore[union-attr]  # alive() means proc is set
                    c.stop_how = how
                    c.stopped = True
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for c in live:
                try:
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))  # type: ignore[union-attr]  # as above
                except subprocess.TimeoutExpired:
                    pass
            live = [c for c in live if c.alive()]
            if not live:
                break
        for c in group:
            if c.proc is not None and not c.died:
                log.info("up stopped name=%s rc=%s how=%s", c.name, c.returncode, c.stop_how or "exited")

    def stop(self) -> None:
        """Stop everything: agents and operator, then world, recorder (it flushes), router last."""
        self.check()
        self.stopping = True
        order = [
            [c for n, c in self.children.items() if n.startswith("agent-") or n in ("operator", "view")],
            [c for n, c in self.children.items() if n == "world"],
            [c for n, c in self.children.items() if n == "recorder"],
            [c for n, c in self.children.items() if n == "router"],
        ]
        for group in order:
            if group:
                self.stop_group(group)

    def unclean(self) -> list[Child]:
        """Children that did not exit with status 0 on SIGINT (or that died)."""
        return [
            c
            for c in self.children.values()
            if c.died or c.stop_how in ("SIGTERM", "SIGKILL") or (c.returncode not in (0, None))
        ]

    def stop_lines(self) -> str:
        return "\n".join(f"{c.name} pid={c.pid} rc={c.returncode} how={c.stop_how}" for c in self.children.values())

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# ---------------------------------------------------------------- live status


STATUS_KINDS = ("telemetry", "truth", "op")
"""What ``up``'s status listens to, of what the recorder's user may read (:data:`phalanx.roles.RECORDER`)."""


def _monitor(fleet: Fleet, board):
    """Open the launcher's own session (as the recorder role: it may only listen): telemetry,
    truth and the operator's commands, for the status and the verdict, and every session's
    liveliness token (a second session holding one user's credentials)."""
    session = open_client(fleet.creds("recorder"), connect_timeout_ms=5000)
    f = fleet.scenario.fleet
    subs = [
        session.declare_subscriber(use.expr(f), lambda s: board.receive(str(s.key_expr), s.payload.to_bytes()))
        for use in roles.RECORDER.reads
        if use.kind in STATUS_KINDS
    ]
    return session, subs, SessionCensus(session, f)


def write_report(recording: Path) -> str:
    """Compute the report of a recording, write ``<recording>.report.json``, return its text."""
    rep = compute_report(read_recording(recording))
    recording.with_suffix(".report.json").write_text(report_to_json(rep) + "\n")
    return format_report(rep)


def say(text: str) -> None:
    """Print a result line on stdout. A reader that went away does not end the run: with ``up |
    tee up.log``, Ctrl-C reaches tee too and it dies first, so the pipe is closed; from then on
    stdout goes to /dev/null (also for the interpreter's flush at exit, which would turn the exit
    status into 120), and the verdict, ``up.json`` and the exit status are what they would be."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, sys.stdout.fileno())
        finally:
            os.close(devnull)
        log.info("up stdout closed (its reader is gone); results are in the run directory")


def up(opts: LaunchOptions) -> int:  # noqa: C901 - the run's life in order: start, supervise, status, stop, report, verdict
    """Run a fleet until ``opts.duration_s`` or SIGINT/SIGTERM; returns the exit status.

    Dead children are restarted (:mod:`phalanx.runtime.supervisor`, unless ``opts.restart`` is
    false); the run ends with a health verdict (:mod:`phalanx.runtime.status`): 0 only if it is
    healthy and every process still running at the stop exited cleanly.
    """
    if opts.view_port is not None:  # checked with the router's, before anything starts
        if opts.view_port == opts.port:
            raise InputError(f"--view-port {opts.view_port} is the router's --port; give the cockpit another one")
        if not port_free(opts.view_port):
            raise InputError(f"--view-port {opts.view_port} on 127.0.0.1 is in use; pass --view-port with a free one")
    overrides, scenario = resolve_fleet(opts.scenario, opts.overrides, opts.agents)
    fleet = Fleet(
        opts.scenario,
        overrides,
        port=opts.port,
        run_dir=opts.run_dir,
        record=opts.record,
        include_scans=opts.include_scans,
        extra_agent_args=opts.extra_agent_args,
        stop_timeout_s=opts.stop_timeout_s,
        force=opts.force,
        restart=opts.restart,
        scenario=scenario,
    )
    duration = float(opts.duration_s if opts.duration_s is not None else fleet.scenario.duration_s)
    if duration <= 0:
        raise InputError(f"--duration {duration!r} must be greater than zero seconds")
    stop = threading.Event()

    def handler(signum, _frame):
        log.info("up stopping (signal %s)", signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    subs: list = []
    census: SessionCensus | None = None
    duplicates: dict[str, int] = {}  # user -> most sessions seen at once, over the run
    board = FleetStatus(fleet.scenario)
    supervisor = Supervisor(fleet, enabled=opts.restart)
    reconnect = ReconnectWatch("127.0.0.1", fleet.port)
    dead_at_stop: list[str] = []
    final: dict | None = None

    def recorded_bytes() -> int:
        segs = [fleet.record, *fleet.record.parent.glob(f"{fleet.record.stem}.*{fleet.record.suffix}")]
        return sum(p.stat().st_size for p in segs if p.exists() and not p.name.endswith(".report.json"))

    def processes() -> dict:
        return {n: (c.pid, c.alive(), f"rc={c.returncode}") for n, c in fleet.children.items()}

    registration: Registration | None = None

    def publish_state(elapsed: float) -> None:  # for phalanx ps
        if registration is not None:
            restarts = supervisor.restarts_by_name()
            registration.update(
                {
                    n: {"pid": c.pid, "alive": c.alive(), "restarts": restarts.get(n, 0)}
                    for n, c in fleet.children.items()
                },
                elapsed,
                duration,
            )

    try:
        fleet.start()
        registration = Registration(fleet.scenario.fleet, fleet.run.path, fleet.port)
        if opts.view_port is not None:  # --view: the cockpit (phalanx/view), stopped with the agents
            fleet.spawn("view", fleet.view_argv(opts.view_port))
            log.info("up view at http://127.0.0.1:%d/", opts.view_port)
        t0 = time.monotonic()
        try:
            session, subs, census = _monitor(fleet, board)
        except Exception as exc:  # noqa: BLE001 - the run goes on without the table
            log.warning("up status unavailable: %s", exc)
        live = None
        if opts.status and sys.stderr.isatty():
            live = Live(board.table("phalanx up", processes()), console=Console(stderr=True), refresh_per_second=2)
            live.start()
        next_line = 5.0
        next_state = 0.0
        try:
            while not stop.is_set():
                elapsed = time.monotonic() - t0
                if elapsed >= duration:
                    break
                if elapsed >= next_state:
                    publish_state(elapsed)
                    next_state = elapsed + 1.0
                if "router" in supervisor.poll():  # the main thread: see the supervisor on parent death
                    reconnect.started()
                reconnect.poll(board)
                if "router" in supervisor.gave_up():
                    log.warning("up router gone for good; stopping the run")
                    break
                if census is not None:
                    for user, zids in census.duplicates().items():
                        if user not in duplicates:
                            log.warning("up duplicate login user=%s sessions=%d", user, len(zids))
                        duplicates[user] = max(duplicates.get(user, 0), len(zids))
                    strangers = census.unidentified()  # announced by the router (runtime/logins.py)
                    if strangers:
                        if UNIDENTIFIED not in duplicates:
                            log.warning("up unidentified session %s: no identity names it", ",".join(strangers))
                        duplicates[UNIDENTIFIED] = max(duplicates.get(UNIDENTIFIED, 0), len(strangers))
                if live is not None:
                    title = (
                        f"phalanx up  fleet={fleet.scenario.fleet}  t={elapsed:5.1f}/{duration:g} s  "
                        f"run dir {fleet.run.path}"
                    )
                    live.update(
                        board.table(
                            title, processes(), board.fleet_line(recorded_bytes(), supervisor.summary(), duplicates)
                        )
                    )
                elif opts.status and elapsed >= next_line:
                    snap = board.snapshot()
                    alive = sum(c.alive() for c in fleet.children.values())
                    worst = max((r["worst_error_mm"] for r in snap["robots"].values()), default=math.nan)
                    tracked = sum(r["tracked"] for r in snap["robots"].values())
                    expected = sum(r["expected"] for r in snap["robots"].values())
                    stale = sum(r["stale"] for r in snap["robots"].values())
                    log.info(
                        "up status t=%.1f alive=%d/%d ticks=%d worst_edge_error_mm=%.1f tracked=%d/%d stale=%d "
                        "true_shape_error_mm=%.1f world_lag_ms=%.0f recorded_bytes=%d %s duplicate_logins=%s",
                        elapsed,
                        alive,
                        len(fleet.children),
                        sum(r["ticks"] for r in snap["robots"].values()),
                        worst,
                        tracked,
                        expected,
                        stale,
                        snap["true_error_mm"],
                        snap["world_lag_ms"],
                        recorded_bytes(),
                        supervisor.summary(),
                        ",".join(f"{u}:{n}" for u, n in sorted(duplicates.items())) or "none",
                    )
                    next_line += 5.0
                stop.wait(0.25)
        finally:
            if live is not None:
                live.stop()
    finally:
        if registration is not None:
            registration.close()
        supervisor.poll(start=False)
        final = board.snapshot()
        dead_at_stop = sorted(
            {c.name for c in fleet.children.values() if not c.alive()}
            | set(supervisor.gave_up())
            | set(supervisor.pending())
        )
        for sub in subs:
            sub.undeclare()
        if census is not None:
            census.close()
        if session is not None:
            session.close()
        fleet.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    died = len(fleet.died)
    unclean = [c for c in fleet.unclean() if not c.died]
    report_error = None
    if opts.report:
        if fleet.record.exists():
            try:
                summary = write_report(fleet.record)
            except Exception as exc:  # noqa: BLE001 - a failed report is a verdict, not a crash
                report_error = f"{type(exc).__name__}: {exc}"
                log.warning("up report failed: %s", report_error)
            else:
                say(summary)
                say(f"recording {fleet.record}  report {fleet.record.with_suffix('.report.json')}")
        else:
            report_error = f"no recording at {fleet.record}"
    v = verdict(final, dead=dead_at_stop, report_error=report_error, duplicate_logins=sorted(duplicates))
    say(v.line().removeprefix("up "))
    log.info(v.line())
    code = 0 if v.healthy and not unclean else 1
    log.info(
        "up done exit=%d died=%d unclean=%d %s healthy=%s run_dir=%s",
        code,
        died,
        len(unclean),
        supervisor.summary(),
        "yes" if v.healthy else "no",
        fleet.run.path,
    )
    write_summary(
        fleet.run.path / "up.json",
        exit_code=code,
        verdict=v,
        status=final,
        died=died,
        unclean=[c.name for c in unclean],
        restarts=supervisor.restarts_by_name(),
        reconnect_s=[r[0] for r in reconnect.results],
    )
    return code
