"""The Zenoh router of a run: a Python session in router mode with the fleet's ACL.

``phalanx router [--run-dir DIR] [--print-config]`` calls :func:`router_main`. The same
configuration works with the official ``zenohd``::

    phalanx router --run-dir DIR --print-config > router.json5 && zenohd -c router.json5

Log lines (stable, greppable)::

    router run dir /tmp/phalanx-paper-x1 (created)
    router listening on tcp/127.0.0.1:7447 fleet=paper robots=4
    router stopping (signal SIGTERM)
    router stopped
"""

from __future__ import annotations

import logging
import sys
import threading
from pathlib import Path

import zenoh

from phalanx.errors import InputError
from phalanx.runtime.lifecycle import install_stop_signals, restore_signals, wait_for_stop
from phalanx.wire import session as wire_session
from phalanx.wire.session import DEFAULT_ENDPOINT, RUN_FILE, RunDir

log = logging.getLogger("phalanx.router")


class RouterError(InputError):
    """The router could not start (port in use, bad dictionary); the message says why."""


def run_router(run_dir: RunDir, stop: threading.Event | None = None, duration_s: float | None = None,
               *, listen: str | None = None) -> None:
    """Run the router until ``stop`` is set, ``duration_s`` [s] has passed, or SIGINT/SIGTERM.

    Opens a router-mode session with :func:`phalanx.wire.session.router_config`, logs
    ``router listening on <endpoint> fleet=<fleet> robots=<n>``, blocks, closes the session.
    Raises :class:`RouterError` if the session cannot be opened (e.g. the port is in use).
    """
    stop = stop or threading.Event()
    endpoint = listen or run_dir.endpoint
    conf = zenoh.Config.from_json5(wire_session.router_config_json5(run_dir, listen=listen))
    previous = install_stop_signals(stop, "router")
    try:
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise RouterError(f"router could not listen on {endpoint}: {exc}; is another router "
                              "running there? pick another port with the run directory's endpoint") from None
        with session:
            log.info("router listening on %s fleet=%s robots=%d", endpoint, run_dir.fleet, len(run_dir.robots))
            wait_for_stop(stop, duration_s)
        log.info("router stopped")
    finally:
        restore_signals(previous)


def prepare_run_dir(run_dir: Path | None, fleet: str = "paper", robots: list[int] | None = None,
                    endpoint: str = DEFAULT_ENDPOINT) -> RunDir:
    """Load ``run_dir`` if it holds a run, otherwise create one there (or in a temp dir if None)."""
    if run_dir is not None and (Path(run_dir) / RUN_FILE).exists():
        run = wire_session.load_run_dir(run_dir)
        log.info("router run dir %s (loaded)", run.path)
        return run
    robots = list(robots) if robots is not None else [1, 2, 3, 4]
    run = wire_session.create_run_dir(fleet, robots, endpoint, path=run_dir)
    log.info("router run dir %s (created)", run.path)
    return run


def router_main(run_dir: Path | None = None, print_config: bool = False, *, fleet: str = "paper",
                robots: list[int] | None = None, endpoint: str = DEFAULT_ENDPOINT,
                listen: str | None = None, duration_s: float | None = None) -> int:
    """``phalanx router``: run the router of ``run_dir`` (created if missing) or print its config.

    ``fleet``, ``robots`` and ``endpoint`` are used only when a new run directory is created.
    ``listen`` overrides the listening endpoint (e.g. ``tcp/0.0.0.0:7447`` in a container).
    With ``print_config`` the json5 configuration goes to stdout and nothing runs. Returns the
    process exit status.
    """
    run = prepare_run_dir(run_dir, fleet, robots, endpoint)
    if print_config:
        sys.stdout.write(wire_session.router_config_json5(run, listen=listen))
        return 0
    run_router(run, duration_s=duration_s, listen=listen)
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
