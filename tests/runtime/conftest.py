"""Shared fixtures for tests that need a real Zenoh router and real client sessions.

Everything runs on 127.0.0.1 on free ports, every wait is bounded, every process and session
is stopped at teardown.

- ``make_run_dir(fleet="test", robots=(1, 2, 3))`` -> :class:`RunDir` on a free loopback port.
- ``run_dir``: ``make_run_dir()`` (fleet ``test``, robots 1-3).
- ``start_router(run_dir)`` -> :class:`RouterProcess`: ``phalanx router`` in a
  subprocess, returned once it logs ``router listening``; stopped with SIGINT at teardown.
- ``router``: ``start_router(run_dir)``.
- ``open_client(user, run_dir=None)`` -> an open client ``zenoh.Session`` for ``user`` of
  ``run_dir`` (default: the ``run_dir`` fixture), closed at teardown.
- helpers live in ``tests.runtime.helpers`` (free ports, bounded waits, processes, collectors).

Never fork after a session is open: processes are started with :mod:`subprocess` only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from phalanx.runtime import session as runtime_session
from phalanx.runtime.session import RunDir
from tests.runtime.helpers import ROUTER_START_TIMEOUT_S, RouterProcess, free_port, spawn


@pytest.fixture
def make_run_dir(tmp_path: Path) -> Callable[..., RunDir]:
    """Factory: ``make_run_dir(fleet="test", robots=(1, 2, 3))`` -> a fresh run dir on a free port."""
    count = 0

    def _make(fleet: str = "test", robots=(1, 2, 3)) -> RunDir:
        nonlocal count
        count += 1
        return runtime_session.create_run_dir(
            fleet, list(robots), f"tcp/127.0.0.1:{free_port()}", path=tmp_path / f"run{count}"
        )

    return _make


@pytest.fixture
def run_dir(make_run_dir) -> RunDir:
    """A run dir for fleet ``test`` with robots 1-3 on a free loopback port."""
    return make_run_dir()


@pytest.fixture
def start_router(tmp_path: Path) -> Iterator[Callable[[RunDir], RouterProcess]]:
    """Factory: ``start_router(run_dir)`` -> a router subprocess that is listening; all stopped at teardown."""
    routers: list[RouterProcess] = []

    def _start(run: RunDir) -> RouterProcess:
        log_path = tmp_path / f"router-{len(routers) + 1}.log"
        proc = spawn("router", "--run-dir", str(run.path), log_path=log_path)
        router = RouterProcess(run, proc)
        routers.append(router)
        if not proc.wait_for_log("router listening on", ROUTER_START_TIMEOUT_S):
            router.stop()
            pytest.fail(f"router did not start within {ROUTER_START_TIMEOUT_S} s:\n{proc.log_text()}")
        return router

    yield _start
    for r in routers:
        r.stop()


@pytest.fixture
def router(run_dir: RunDir, start_router) -> RouterProcess:
    """A router subprocess for ``run_dir``, listening."""
    return start_router(run_dir)


@pytest.fixture
def open_client(run_dir: RunDir) -> Iterator[Callable[..., object]]:
    """Factory: ``open_client(user, run_dir=None)`` -> an open client session; all closed at teardown."""
    sessions = []

    def _open(user: str, run: RunDir | None = None):
        s = runtime_session.open_session(run or run_dir, user)
        sessions.append(s)
        return s

    yield _open
    for s in reversed(sessions):
        s.close()
