"""The fleet as data: one plan of a run's processes, from which everything that starts them is made.

A :class:`FleetPlan` lists, per process: its name, role, Zenoh user, command line (always
``phalanx <role> ...``), its own credentials file, its own configuration file (agents: the
:class:`phalanx.scenario.agent_config.AgentConfig` written by :func:`write_agent_configs`), the processes it
needs first, its restart policy and its health check. Three things are made from one plan and
nothing else:

- ``phalanx up`` (:class:`phalanx.runtime.launcher.Fleet`) spawns the ``local`` plan's argv;
- :func:`compose_document` renders the ``compose`` plan as a Compose file (serialized with
  :mod:`json`, which is valid YAML; ``phalanx compose``);
- :func:`shell_lines` renders the ``local`` plan for ``docker/run-fleet.sh``.

``phalanx validate --plan [--json]`` prints the plan itself.

Two targets, one shape. ``local``: every path is a path on this host, inside the run directory,
clients connect to the endpoint in their credentials file (``tcp/127.0.0.1:PORT``).
``compose``: each process is one container of the image, which sees exactly the files in its
``mounts`` (its own credentials at ``/run/phalanx/credentials.json``, an agent its own config at
``/run/phalanx/agent.json``; host paths relative to the compose file's directory) and connects to
``tcp/router:7447`` on the compose network.

Supervision is the role table's (:mod:`phalanx.roles`) on both targets: a process whose roles
restart has ``restart="on-failure"`` (``phalanx up``'s supervisor restarts it with the role's
backoff and budget, resuming from its snapshot or state file; Compose restarts its container),
every other ``"no"``; ``restart=False`` (``up --no-restart``) makes every process ``"no"``.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import msgspec

from phalanx.errors import InputError
from phalanx.roles import ROLES, process_policy
from phalanx.runtime import health, yaml_text
from phalanx.runtime.session import FIXED_USERS, agent_user
from phalanx.scenario.agent_config import AgentConfig, agent_config
from phalanx.scenario.schema import Scenario

Role = Literal["router", "recorder", "world", "operator", "agent"]
Restart = Literal["no", "on-failure", "always", "unless-stopped"]
Target = Literal["local", "compose"]

PROGRAM = "phalanx"
"""argv[0] of every process in a plan: the one ``phalanx`` command."""

ROUTER_PORT = 7447
CONTAINER_DIR = "/run/phalanx"
CONTAINER_CREDENTIALS = f"{CONTAINER_DIR}/credentials.json"
CONTAINER_AGENT_CONFIG = f"{CONTAINER_DIR}/agent.json"
CONTAINER_RUN_DIR = f"{CONTAINER_DIR}/run"
CONTAINER_OUT_DIR = f"{CONTAINER_DIR}/out"
CONTAINER_SCENARIO = f"{CONTAINER_DIR}/scenario.toml"
IMAGE = "phalanx:latest"
IMAGE_UID = 1000
"""The image's non-root user (``phalanx``, uid and gid 1000) that every container runs as."""

HUB_NETWORK = "hub"
ROBOTS_NETWORK = "robots"
"""The two networks of ``phalanx compose --multihost`` (``robots`` is internal: no way out but the site router)."""

AGENTS_DIR = "agents"
"""``<run dir>/agents/agent-K.json``: robot K's :class:`~phalanx.scenario.agent_config.AgentConfig`, 0600."""


class _Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class Healthcheck(_Spec, frozen=True):
    """A command that exits 0 when the process is healthy (:mod:`phalanx.runtime.health`).

    Probed every ``interval_s``, the first time that long after the start: a process that waits
    for another's health (compose ``service_healthy``) starts within about that of it being
    ready. A probe is one ``grep`` over the socket tables, cheap enough to run every 2 s."""

    argv: list[str]
    interval_s: float = 2.0
    timeout_s: float = 10.0
    retries: int = 3
    start_period_s: float = 30.0


class Mount(_Spec, frozen=True):
    """A host file or directory a container sees (compose target only)."""

    source: str
    target: str
    read_only: bool = True


class Process(_Spec, frozen=True):
    """One process of a run (one container with the compose target)."""

    name: str
    role: Role
    user: str | None
    """Its Zenoh username (the router has none: it authenticates the others)."""
    argv: list[str]
    credentials: str | None
    """Its own credentials file, as the process sees it."""
    config: str | None = None
    """Its own configuration file (agents), as the process sees it."""
    depends_on: list[str] = []
    restart: Restart = "no"
    healthcheck: Healthcheck | None = None
    mounts: list[Mount] = []
    networks: list[str] = []
    ports: list[str] = []


class FleetPlan(_Spec, frozen=True):
    """Every process of one run, in start order (the router first)."""

    target: Target
    fleet: str
    robots: list[int]
    scenario: str
    overrides: list[str]
    run_dir: str
    """The run directory (compose: relative to the compose file's directory)."""
    record: str
    """The recording the recorder writes, as the recorder sees it."""
    processes: list[Process]
    image: str = IMAGE
    resolved: str | None = None
    """The resolved scenario file the world and the keeper read (``phalanx up``), if any."""

    def process(self, name: str) -> Process:
        for p in self.processes:
            if p.name == name:
                return p
        raise InputError(
            f"process {name!r} is not in the plan; processes are " + ", ".join(p.name for p in self.processes)
        )

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.processes]


def _sets(overrides: list[str]) -> list[str]:
    out: list[str] = []
    for s in overrides:
        out += ["--set", s]
    return out


def build_plan(  # noqa: C901 - one branch per process kind and target of the fleet's plan
    scenario: Scenario,
    scenario_path: str,
    overrides: Sequence[str] = (),
    *,
    target: Target = "local",
    run_dir: str | Path = "./run",
    port: int = ROUTER_PORT,
    record: str | Path | None = None,
    include_scans: bool = True,
    play_script: bool = True,
    agents: list[int] | None = None,
    extra_agent_args: Sequence[str] = (),
    publish: str | None = None,
    scenario_mount: str | None = None,
    out_dir: str = "./out",
    site: str | None = None,
    restart: bool = True,
    resolved: str | None = None,
) -> FleetPlan:
    """The plan of a run of ``scenario`` (resolved from ``scenario_path`` with ``overrides``).

    ``local``: ``run_dir`` is the run directory on this host, the router listens on
    ``127.0.0.1:port``; ``record`` defaults to ``<run dir>/run.mcap``. ``compose``: ``run_dir``
    and ``out_dir`` are host paths relative to the compose file; ``scenario_path`` is the
    scenario as the world and operator containers see it (an example inside the image), or
    ``scenario_mount`` is a host file mounted there; ``publish`` (``[HOST:]PORT``) publishes the
    router's port on the host. ``agents`` restricts the agents started (default: every robot).

    ``site`` (compose only): two hosts in containers. The hub router, world, recorder and
    operator are on network ``hub``; the agents are on network ``robots`` (internal) with a site
    router ``router-<site>``, which is on both and links to the hub as user ``router-<site>``
    (``phalanx router --site``); its uplink is its first interface, ``eth0`` (``hub`` has the
    higher priority).

    ``restart``: each process's restart as the role table says (False: none restarts).
    ``resolved`` (local only): the scenario resolved once (``<run dir>/scenario.resolved.json``),
    which the world and the keeper read instead of resolving ``scenario_path`` themselves.
    """
    overrides = list(overrides)

    def restart_of(process: str) -> Restart:
        return "on-failure" if restart and process_policy(process).restart else "no"

    robots = [r.id for r in scenario.robots]
    agent_ids = list(robots if agents is None else agents)
    for r in agent_ids:
        if r not in robots:
            raise InputError(f"agent {r} is not a robot of the fleet (robots {robots}); pick ids among them")
    sets = _sets(overrides)
    local = target == "local"
    rd = str(run_dir)
    if local:
        scen = str(scenario_path) if resolved is None else resolved
        if resolved is not None:
            sets = []  # applied before it was resolved
        creds = {u: f"{rd}/credentials/{u}.json" for u in _users(agent_ids)}
        config = {r: f"{rd}/{AGENTS_DIR}/agent-{r}.json" for r in agent_ids}
        rec = str(record) if record is not None else f"{rd}/run.mcap"
        endpoint: list[str] = []
        router_argv = [PROGRAM, "router", "--run-dir", rd]
        router_health = health.listening_probe(port)
    else:
        scen = CONTAINER_SCENARIO if scenario_mount else str(scenario_path)
        creds = {u: CONTAINER_CREDENTIALS for u in _users(agent_ids)}
        config = {r: CONTAINER_AGENT_CONFIG for r in agent_ids}
        rec = str(record) if record is not None else f"{CONTAINER_OUT_DIR}/run.mcap"
        endpoint = ["--endpoint", f"tcp/router:{ROUTER_PORT}"]
        router_argv = [PROGRAM, "router", "--run-dir", CONTAINER_RUN_DIR, "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"]
        router_health = health.listening_probe(ROUTER_PORT)
        port = ROUTER_PORT
    client_health = health.connected_probe(port)

    def own(user: str, *extra: Mount) -> list[Mount]:
        if local:
            return []
        return [Mount(source=f"{rd}/credentials/{user}.json", target=CONTAINER_CREDENTIALS), *extra]

    scen_mounts = [] if local or not scenario_mount else [Mount(source=scenario_mount, target=CONTAINER_SCENARIO)]
    deps = ["router"]
    if site is not None and local:
        raise InputError("site routers are rendered for compose only (--multihost); on hosts see docs/DEPLOY.md")
    hub_net = [] if site is None else [HUB_NETWORK]
    procs = [
        Process(
            name="router",
            role="router",
            restart=restart_of("router"),
            user=None,
            argv=router_argv,
            credentials=None,
            networks=hub_net,
            healthcheck=Healthcheck(argv=router_health, start_period_s=15.0),
            mounts=[]
            if local
            else [
                Mount(source=f"{rd}/run.json", target=f"{CONTAINER_RUN_DIR}/run.json"),
                Mount(source=f"{rd}/router", target=f"{CONTAINER_RUN_DIR}/router"),
            ],
            ports=[] if local or publish is None else [_port(publish)],
        ),
        Process(
            name="recorder",
            role="recorder",
            restart=restart_of("recorder"),
            user="recorder",
            argv=[
                PROGRAM,
                "record",
                "--out",
                rec,
                "--credentials",
                creds["recorder"],
                *endpoint,
                "--scans" if include_scans else "--no-scans",
            ],
            credentials=creds["recorder"],
            depends_on=deps,
            healthcheck=Healthcheck(argv=client_health),
            networks=hub_net,
            mounts=own(
                "recorder", *([] if local else [Mount(source=out_dir, target=CONTAINER_OUT_DIR, read_only=False)])
            ),
        ),
        Process(
            name="world",
            role="world",
            restart=restart_of("world"),
            user="world",
            argv=[
                PROGRAM,
                "world",
                scen,
                *sets,
                "--credentials",
                creds["world"],
                *endpoint,
                *(["--snapshot", f"{rd}/world.snapshot.json"] if local else []),
            ],
            credentials=creds["world"],
            depends_on=deps,
            healthcheck=Healthcheck(argv=client_health),
            networks=hub_net,
            mounts=own("world", *scen_mounts),
        ),
        Process(
            name="operator",
            role="operator",
            restart=restart_of("operator"),
            user="operator",
            argv=[
                PROGRAM,
                "operator",
                "--scenario",
                scen,
                *sets,
                "--credentials",
                creds["operator"],
                *endpoint,
                "serve",
                "--play-scenario" if play_script else "--no-play-scenario",
                *(["--state", f"{rd}/operator.state.json"] if local else []),
            ],
            credentials=creds["operator"],
            depends_on=deps,
            healthcheck=Healthcheck(argv=client_health),
            networks=hub_net,
            mounts=own("operator", *scen_mounts),
        ),
    ]
    agent_deps, agent_nets = deps, []
    if site is not None:
        name = f"router-{site}"
        own_creds = f"{CONTAINER_RUN_DIR}/credentials/{name}.json"
        procs.insert(
            1,
            Process(
                name=name,
                role="router",
                restart=restart_of("router"),
                user=name,
                argv=[
                    PROGRAM,
                    "router",
                    "--run-dir",
                    CONTAINER_RUN_DIR,
                    "--site",
                    site,
                    "--connect",
                    f"tcp/router:{ROUTER_PORT}",
                    "--uplink-interface",
                    "eth0",
                    "--listen",
                    f"tcp/0.0.0.0:{ROUTER_PORT}",
                ],
                credentials=own_creds,
                depends_on=deps,
                healthcheck=Healthcheck(argv=router_health, start_period_s=15.0),
                mounts=[*procs[0].mounts, Mount(source=f"{rd}/credentials/{name}.json", target=own_creds)],
                networks=[HUB_NETWORK, ROBOTS_NETWORK],
            ),
        )
        endpoint = ["--endpoint", f"tcp/{name}:{ROUTER_PORT}"]
        agent_deps, agent_nets = [name], [ROBOTS_NETWORK]
    for r in agent_ids:
        u = agent_user(r)
        procs.append(
            Process(
                name=u,
                role="agent",
                restart=restart_of("agent"),
                user=u,
                argv=[PROGRAM, "agent", "--config", config[r], "--credentials", creds[u], *endpoint, *extra_agent_args],
                credentials=creds[u],
                config=config[r],
                depends_on=agent_deps,
                networks=agent_nets,
                healthcheck=Healthcheck(argv=client_health),
                mounts=own(
                    u,
                    *(
                        []
                        if local
                        else [Mount(source=f"{rd}/{AGENTS_DIR}/agent-{r}.json", target=CONTAINER_AGENT_CONFIG)]
                    ),
                ),
            )
        )
    return FleetPlan(
        target=target,
        fleet=scenario.fleet,
        robots=robots,
        scenario=str(scenario_path) if local else scen,
        overrides=overrides,
        run_dir=rd,
        record=rec,
        processes=procs,
        resolved=resolved if local else None,
    )


def _users(agent_ids: list[int]) -> list[str]:
    return [*FIXED_USERS, *(agent_user(r) for r in agent_ids)]


def _port(publish: str) -> str:
    """``PORT`` or ``HOST:PORT`` -> a compose port mapping to the router's 7447."""
    host, _, port = publish.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--publish {publish!r}: give PORT or HOST:PORT, e.g. 127.0.0.1:7447")
    return f"{host or '127.0.0.1'}:{port}:{ROUTER_PORT}"


# ---------------------------------------------------------------- files the plan names


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` with mode 0600 from the start (never readable by others)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def write_agent_configs(scenario: Scenario, run_dir: Path, robots: list[int] | None = None) -> dict[int, Path]:
    """Write robot K's :class:`~phalanx.scenario.agent_config.AgentConfig` to ``<run dir>/agents/agent-K.json``
    (msgspec JSON, mode 0600, directory 0700) for every robot; returns the paths."""
    d = Path(run_dir) / AGENTS_DIR
    d.mkdir(mode=0o700, exist_ok=True)
    os.chmod(d, 0o700)
    out = {}
    for r in robots if robots is not None else [x.id for x in scenario.robots]:
        p = d / f"agent-{r}.json"
        write_private(p, msgspec.json.format(msgspec.json.encode(agent_config(scenario, r)), indent=2) + b"\n")
        out[r] = p
    return out


def read_agent_config(path: str | Path) -> AgentConfig:
    """The :class:`~phalanx.scenario.agent_config.AgentConfig` in ``path`` (written by :func:`write_agent_configs`)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(
            f"--config {p}: no such file; pass <run dir>/{AGENTS_DIR}/agent-K.json as written "
            "by `phalanx up` or `phalanx compose --setup`"
        ) from None
    except OSError as exc:
        raise InputError(f"--config {p}: cannot read it ({exc.strerror}); it must be readable by this user") from None
    try:
        return msgspec.json.decode(data, type=AgentConfig)
    except msgspec.DecodeError as exc:
        raise InputError(
            f"--config {p} is not an agent configuration ({exc}); write it again with "
            "`phalanx compose --setup` or `phalanx up`"
        ) from None


# ---------------------------------------------------------------- renderings


def plan_to_json(plan: FleetPlan) -> str:
    return msgspec.json.format(msgspec.json.encode(plan), indent=2).decode()


def plan_text(plan: FleetPlan) -> str:
    """The plan as a human reads it: one block per process."""
    lines = [
        f"plan target={plan.target} fleet={plan.fleet} robots={len(plan.robots)} run_dir={plan.run_dir} "
        f"record={plan.record}"
    ]
    for p in plan.processes:
        lines.append(
            f"  {p.name}: role={p.role} user={p.user or '-'} restart={p.restart} after={','.join(p.depends_on) or '-'}"
        )
        lines.append(f"    argv: {shlex.join(p.argv)}")
        if p.credentials:
            lines.append(f"    credentials: {p.credentials}")
        if p.config:
            lines.append(f"    config: {p.config}")
        if p.healthcheck:
            lines.append(f"    health: {shlex.join(p.healthcheck.argv)} every {p.healthcheck.interval_s:g} s")
        for m in p.mounts:
            lines.append(f"    mount: {m.source} -> {m.target}{' (ro)' if m.read_only else ''}")
    return "\n".join(lines)


def shell_lines(plan: FleetPlan) -> str:
    """The ``local`` plan as lines ``docker/run-fleet.sh`` sources: ``start NAME ARGV...`` per
    process, with ``ready NAME`` after each process that others depend on (shell-quoted argv)."""
    if plan.target != "local":
        raise InputError("the shell launcher runs the local plan; build it with target='local'")
    needed = {d for p in plan.processes for d in p.depends_on}
    out = []
    for p in plan.processes:
        out.append(shlex.join(["start", p.name, *p.argv]))
        if p.name in needed and p.healthcheck is not None:
            out.append(shlex.join(["ready", p.name, *p.healthcheck.argv]))
    return "\n".join(out) + "\n"


def _duration(s: float) -> str:
    return f"{s:g}s"


def compose_document(  # noqa: C901 - one branch per Compose key a process may carry
    plan: FleetPlan,
    *,
    build_context: str = "..",
    dockerfile: str = "docker/Dockerfile",
    setup_argv: list[str] | None = None,
    setup_volumes: Sequence[str] = (),
    stop_grace_s: float = 10.0,
) -> dict[str, Any]:
    """The Compose file of a ``compose`` plan, as a dict: one service per process.

    Valid for ``docker compose`` (v2) and ``docker-compose`` 1.29: no top-level ``name`` or
    ``version``, long-form ``depends_on`` (start once the router is healthy), ``init`` so the
    process is not PID 1, ``stop_signal: SIGINT`` with a grace period. ``setup_argv``: the
    ``phalanx compose ... --setup`` command of a ``setup`` service (profile ``setup``, run as
    root, which makes the run directory owned by the image's user; the only service that builds
    the image).
    """
    if plan.target != "compose":
        raise InputError("compose_document needs a plan built with target='compose'")
    services: dict[str, dict[str, Any]] = {}
    if setup_argv is not None:
        services["setup"] = {
            "image": plan.image,
            "build": {"context": build_context, "dockerfile": dockerfile},
            "profiles": ["setup"],
            "user": "0:0",
            "network_mode": "none",
            "command": setup_argv[1:],
            "volumes": [".:/setup", *setup_volumes],
        }
    for p in plan.processes:
        svc: dict[str, Any] = {"image": plan.image, "init": True, "command": p.argv[1:]}
        if p.mounts:
            svc["volumes"] = [f"{m.source}:{m.target}{':ro' if m.read_only else ''}" for m in p.mounts]
        if p.depends_on:
            svc["depends_on"] = {d: {"condition": "service_healthy"} for d in p.depends_on}
        if len(p.networks) == 1:
            svc["networks"] = list(p.networks)
        elif p.networks:  # the first is eth0: the highest priority is attached first
            svc["networks"] = {n: {"priority": 100 * (len(p.networks) - i)} for i, n in enumerate(p.networks)}
        if p.ports:
            svc["ports"] = list(p.ports)
        if p.healthcheck is not None:
            h = p.healthcheck
            svc["healthcheck"] = {
                "test": ["CMD", *h.argv],
                "interval": _duration(h.interval_s),
                "timeout": _duration(h.timeout_s),
                "retries": h.retries,
                "start_period": _duration(h.start_period_s),
            }
        svc["restart"] = p.restart
        svc["stop_signal"] = "SIGINT"
        svc["stop_grace_period"] = _duration(stop_grace_s)
        services[p.name] = svc
    doc: dict[str, Any] = {"services": services}
    nets = sorted({n for p in plan.processes for n in p.networks})
    if nets:
        doc["networks"] = {n: ({"internal": True} if n == ROBOTS_NETWORK else {}) for n in nets}
    return doc


SETUP_COMMENT = (
    "Run once before `up`: writes ./run (credentials, the router's inputs, each agent's own\n"
    "configuration) and ./out, owned by the image's user; the only service that builds the image."
)


def compose_text(plan: FleetPlan, header: list[str], **kwargs: Any) -> str:
    """:func:`compose_document` as YAML (:mod:`phalanx.runtime.yaml_text`) under ``#`` header
    lines, each service with a comment saying what it runs (its role's summary)."""
    comments: dict[tuple[str, ...], str] = {("services", "setup"): SETUP_COMMENT}
    for p in plan.processes:
        hosted = [r for r in ROLES.values() if r.process == p.role]  # the operator's: the keeper first
        summary = hosted[0].summary if hosted else p.name
        robot = p.name.removeprefix("agent-")
        comments[("services", p.name)] = summary.replace("robot K", f"robot {robot}") if robot.isdigit() else summary
    comments[("services",)] = "One container per process; each sees only its own credentials."
    return yaml_text.dump(compose_document(plan, **kwargs), comments, header)
