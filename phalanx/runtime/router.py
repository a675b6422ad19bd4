"""The Zenoh router of a run: a Python session in router mode with the fleet's ACL.

``phalanx router [--run-dir DIR] [--print-config]`` calls :func:`router_main`. The same
configuration works with the official ``zenohd``::

    phalanx router --run-dir DIR --print-config > router.json5 && zenohd -c router.json5

Log lines (stable, greppable)::

    router run dir /tmp/phalanx-paper-x1 (created)
    router listening on tcp/127.0.0.1:7447 fleet=paper robots=4
    router login user=agent-1 session=6f1c... sessions=1      (see phalanx/runtime/logins.py)
    router session user=agent-1 zid=6f1c... from 127.0.0.1:40312 (bound)
    router stopping (signal SIGTERM)
    router stopped

Several hosts (docs/DEPLOY.md): the hub runs on the world's host; each host of agents runs an
site router that connects to it::

    phalanx router --run-dir DIR --listen tcp/10.77.1.1:7447                      # hub
    phalanx router --run-dir DIR --site robots-a --connect tcp/10.77.1.1:7447 \
        --uplink-interface eth0 --listen tcp/127.0.0.1:7447                       # site
"""

from __future__ import annotations

import json
import logging
import resource
import sys
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from phalanx.errors import InputError
from phalanx.runtime import session as runtime_session
from phalanx.runtime.lifecycle import install_stop_signals, restore_signals, wait_for_stop
from phalanx.runtime.logins import FailedLoginWatch, SessionCensus, SessionWatch
from phalanx.runtime.session import DEFAULT_ENDPOINT, RUN_FILE, Ros2Keys, RunDir

if TYPE_CHECKING:
    from phalanx.scenario.schema import Scenario

log = logging.getLogger("phalanx.router")


class RouterError(InputError):
    """The router could not start (port in use, bad dictionary); the message says why."""


def raise_file_limit(needed: int) -> tuple[int, int]:
    """Raise this process's open-file soft limit towards ``needed`` (up to the hard limit).

    Every pending handshake holds a socket; with the default soft limit (often 1024) a flood
    would exhaust the router's descriptors before :data:`~phalanx.runtime.session.ACCEPT_PENDING`.
    Returns (old, new) soft limits.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = needed if hard == resource.RLIM_INFINITY else min(hard, needed)
    if soft != resource.RLIM_INFINITY and want > soft:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
        return soft, want
    return soft, soft


def _ports(endpoints: list[str]) -> set[int]:
    out = set()
    for e in endpoints:
        tail = e.split("#", 1)[0].rpartition(":")[2]
        if tail.isdigit():
            out.add(int(tail))
    return out


def run_router(
    run_dir: RunDir,
    stop: threading.Event | None = None,
    duration_s: float | None = None,
    *,
    listen: str | list[str] | None = None,
    site: str | None = None,
    connect: list[str] | None = None,
    uplink_interfaces: list[str] | None = None,
) -> None:
    """Run the router until ``stop`` is set, ``duration_s`` [s] has passed, or SIGINT/SIGTERM.

    Opens a router-mode session with :func:`phalanx.runtime.session.router_config` (``site``,
    ``connect`` and ``uplink_interfaces`` make it a site router, see there), logs
    ``router listening on <endpoint> fleet=<fleet> robots=<n>``, runs the login census and the
    failed-login watch (:mod:`phalanx.runtime.logins`), blocks, closes the session.
    Raises :class:`RouterError` if the session cannot be opened (e.g. the port is in use).
    """
    stop = stop or threading.Event()
    data = runtime_session.router_config(
        run_dir, listen=listen, site=site, connect=connect, uplink_interfaces=uplink_interfaces
    )
    endpoints = data["listen"]["endpoints"]
    endpoint = " ".join(endpoints)
    conf = zenoh.Config.from_json5(json.dumps(data))
    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh_transport=debug shows why handshakes fail
    unicast = data["transport"]["unicast"]
    old, new = raise_file_limit(runtime_session.ACCEPT_PENDING + unicast["max_sessions"] + 256)
    if new != old:
        log.info("router file limit %d -> %d", old, new)
    previous = install_stop_signals(stop, "router")
    try:
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise RouterError(
                f"router could not listen on {endpoint}: {exc}; is another router "
                "running there? pick another port with the run directory's endpoint"
            ) from None
        with session:
            census = SessionCensus(session, run_dir.fleet)
            sessions = SessionWatch(session, census, run_dir.session_ids(site))
            watch = FailedLoginWatch(session, _ports(endpoints), unicast["accept_timeout"] / 1000.0)
            try:
                if site is None:
                    log.info(
                        "router listening on %s fleet=%s robots=%d max_sessions=%d accept_timeout_ms=%d",
                        endpoint,
                        run_dir.fleet,
                        len(run_dir.robots),
                        unicast["max_sessions"],
                        unicast["accept_timeout"],
                    )
                else:
                    log.info(
                        "router listening on %s fleet=%s robots=%d site=%s hub=%s",
                        endpoint,
                        run_dir.fleet,
                        len(run_dir.sites[site]),
                        site,
                        ",".join(connect or []),
                    )
                wait_for_stop(stop, duration_s)
            finally:
                watch.close()
                sessions.close()
                census.close()
        log.info("router stopped")
    finally:
        restore_signals(previous)


def prepare_run_dir(
    run_dir: Path | None,
    fleet: str = "paper",
    robots: list[int] | None = None,
    endpoint: str = DEFAULT_ENDPOINT,
    sites: dict[str, list[int]] | None = None,
    ros2: dict[int, Ros2Keys] | None = None,
    scenario: Scenario | None = None,
) -> RunDir:
    """Load ``run_dir`` if it holds a run, otherwise create one there (or in a temp dir if None);
    ``ros2``: the robots' ROS 2 keys for a new one whose agents are on the ROS 2 port;
    ``scenario``: a new one also gets each robot's ``agents/agent-K.json`` (all ``phalanx agent``
    reads), so a host of agents needs nothing else from the scenario (docs/DEPLOY.md)."""
    if run_dir is not None and (Path(run_dir) / RUN_FILE).exists():
        run = runtime_session.load_run_dir(run_dir)
        if sites and sites != run.sites:
            raise InputError(
                f"--sites applies to a new run directory only; {run.path} has sites "
                f"{run.sites or 'none'}: create a new one to change them"
            )
        log.info("router run dir %s (loaded)", run.path)
        return run
    robots = list(robots) if robots is not None else [1, 2, 3, 4]
    run = runtime_session.create_run_dir(fleet, robots, endpoint, path=run_dir, sites=sites, ros2=ros2)
    if scenario is not None:
        from phalanx.runtime.plan import write_agent_configs  # start-up: only when made from a scenario

        write_agent_configs(scenario, run.path)
    log.info("router run dir %s (created)", run.path)
    return run


def router_main(
    run_dir: Path | None = None,
    print_config: bool = False,
    *,
    fleet: str = "paper",
    robots: list[int] | None = None,
    endpoint: str = DEFAULT_ENDPOINT,
    listen: str | list[str] | None = None,
    duration_s: float | None = None,
    sites: dict[str, list[int]] | None = None,
    site: str | None = None,
    connect: list[str] | None = None,
    uplink_interfaces: list[str] | None = None,
    ros2: dict[int, Ros2Keys] | None = None,
    scenario: Scenario | None = None,
) -> int:
    """``phalanx router``: run the router of ``run_dir`` (created if missing) or print its config.

    ``fleet``, ``robots``, ``endpoint``, ``sites`` and ``ros2`` are used only when a new run
    directory is created. ``listen`` overrides the listening endpoint(s) (e.g. ``tcp/0.0.0.0:7447`` in a
    container). ``site``, ``connect``, ``uplink_interfaces``: run as that site router.
    With ``print_config`` the json5 configuration goes to stdout and nothing runs; without a
    ``run_dir`` it is a sample whose run directory (its passwords) is deleted again, since no
    client could ever learn them. Returns the process exit status.
    """
    opts: dict[str, Any] = dict(listen=listen, site=site, connect=connect, uplink_interfaces=uplink_interfaces)
    if print_config and run_dir is None:
        with tempfile.TemporaryDirectory(prefix="phalanx-print-config-") as scratch:
            run = prepare_run_dir(Path(scratch) / "run", fleet, robots, endpoint, sites, ros2)
            sys.stdout.write(runtime_session.router_config_json5(run, **opts))
        log.warning(
            "router config printed for a run directory that is gone again: give --run-dir to keep its credentials"
        )
        return 0
    run = prepare_run_dir(run_dir, fleet, robots, endpoint, sites, ros2, scenario)
    if print_config:
        sys.stdout.write(runtime_session.router_config_json5(run, **opts))
        return 0
    run_router(run, duration_s=duration_s, **opts)
    return 0


def serve_router_config(path: Path, stop: threading.Event | None = None) -> None:
    """Run a router from a json5 configuration file until ``stop`` or SIGINT/SIGTERM (a stand-in
    for ``zenohd -c FILE``; tests use it for a router with an extra, privileged user)."""
    stop = stop or threading.Event()
    previous = install_stop_signals(stop, "router")
    try:
        with zenoh.open(zenoh.Config.from_file(str(path))):
            log.info("router listening on config %s", path)
            wait_for_stop(stop)
    finally:
        restore_signals(previous)
    log.info("router stopped")
