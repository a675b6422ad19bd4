"""How every Phalanx process starts and stops: signals set a stop event, loops wait on it."""

from __future__ import annotations

import logging
import signal
import threading
import time

log = logging.getLogger("phalanx.lifecycle")

POLL_S = 0.2
"""How often a waiting process looks at its stop event and deadline [s]."""


def install_stop_signals(stop: threading.Event, role: str = "process") -> dict:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only); returns the previous handlers.

    Logs ``<role> stopping (signal SIGTERM)`` when a signal arrives. Does nothing outside the
    main thread (signals can only be handled there).
    """
    previous: dict = {}
    if threading.current_thread() is not threading.main_thread():
        return previous

    def _handler(signum, _frame):
        log.info("%s stopping (signal %s)", role, signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, _handler)
    return previous


def restore_signals(previous: dict) -> None:
    """Put back handlers returned by :func:`install_stop_signals`."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def wait_for_stop(stop: threading.Event, duration_s: float | None = None) -> None:
    """Block until ``stop`` is set or ``duration_s`` [s; wall time] has passed (forever if None)."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set():
        timeout = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
        if timeout <= 0:
            return
        stop.wait(timeout)
