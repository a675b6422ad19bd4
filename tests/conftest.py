"""Suite-wide fixtures and rules.

Each test leaves the root logger as it found it (:func:`_logging_restored`).

A test that starts a process or opens a Zenoh session is marked, enforced. The fast stage (``-m "not (multiprocess or browser or docker or slow)"``) must not start OS processes,
routers, browsers or containers: those tests carry the ``multiprocess`` (or ``browser`` /
``docker``) marker, so CI runs them in the second stage and a newcomer's quick run stays quick.
For every test without one of those markers, starting a process (``subprocess``,
``multiprocessing``, ``os.posix_spawn``, ``os.fork``) or opening a Zenoh session fails the test
at that call, naming what it started and the marker to add.
"""

from __future__ import annotations

import _posixsubprocess
import logging
import os
import subprocess
from collections.abc import Iterator
from typing import Any

import pytest

PROCESS_MARKERS = ("multiprocess", "browser", "docker")


@pytest.fixture(autouse=True)
def _logging_restored() -> Iterator[None]:
    """Each test leaves the root logger as it found it.

    ``phalanx.cli.setup_logging`` points the root handler at the ``sys.stderr`` of the moment,
    which under typer's ``CliRunner`` is a capture stream closed when the call returns; a later
    test's log lines would then fail in ``emit`` ("--- Logging error ---" and a traceback on the
    real stderr) instead of reaching pytest's capture.
    """
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


class UnmarkedProcessError(RuntimeError):
    """A test without a process marker started a process or opened a Zenoh session."""


def _refuse(test: str, what: str) -> UnmarkedProcessError:
    return UnmarkedProcessError(
        f"{test} {what} but carries none of the markers {', '.join(PROCESS_MARKERS)}; "
        "add @pytest.mark.multiprocess (or browser/docker), or keep the test in-process"
    )


@pytest.fixture(autouse=True)
def _processes_only_when_marked(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    if any(request.node.get_closest_marker(m) for m in PROCESS_MARKERS):
        yield
        return
    test = request.node.nodeid

    def fork_exec(*args: Any, **kwargs: Any) -> Any:
        argv = args[0] if args else "?"
        raise _refuse(test, f"started a process {list(argv) if isinstance(argv, (list, tuple)) else argv!r}")

    def posix_spawn(path: Any, argv: Any, *args: Any, **kwargs: Any) -> Any:
        raise _refuse(test, f"started a process {list(argv)!r}")

    def fork() -> int:
        raise _refuse(test, "forked")

    monkeypatch.setattr(_posixsubprocess, "fork_exec", fork_exec)  # multiprocessing's spawn
    monkeypatch.setattr(subprocess, "_fork_exec", fork_exec)  # subprocess's own alias of it
    monkeypatch.setattr(os, "posix_spawn", posix_spawn)
    monkeypatch.setattr(os, "posix_spawnp", posix_spawn)
    monkeypatch.setattr(os, "fork", fork)
    try:
        import zenoh
    except ImportError:  # pragma: no cover - zenoh is a dependency
        pass
    else:

        def zenoh_open(*args: Any, **kwargs: Any) -> Any:
            raise _refuse(test, "opened a Zenoh session")

        monkeypatch.setattr(zenoh, "open", zenoh_open)
    yield
