"""Helpers for tests that start real processes and a real Zenoh router (the fixtures that use
them are in conftest.py).

- :func:`free_port`, :func:`wait_until`, :func:`wait_matched`, :func:`wait_delivering`, :func:`child_env`;
- :func:`control_arrives` (the positive control that proves a denial without a sleep);
- :class:`Process` and :func:`spawn` (start any ``phalanx <verb>`` with its log in a file);
- :func:`wait_for_recording` (poll a recording while it is written, bounded);
- :class:`Collector` (a callback that records samples, with bounded waits);
- :class:`RouterProcess`.

Never fork after a session is open: processes are started with :mod:`subprocess` only.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from phalanx.recording import read_recording
from phalanx.runtime.session import RunDir
from phalanx.runtime.transport import ROBOT_KEY_RATE_LIMIT_HZ

REPO = Path(__file__).resolve().parents[2]
ROUTER_START_TIMEOUT_S = 15.0
STOP_TIMEOUT_S = 10.0
PUT_SPACING_S = 20.0 / ROBOT_KEY_RATE_LIMIT_HZ
"""Space [s] between two raw puts on one key that all must arrive (:class:`KeyPacer`). The
router's per-key rate limit drops a put that *arrives* sooner than 1/limit (5 ms) after the one
before, and a loaded machine that holds back the sender's or the router's thread delivers two
puts at once: twice the interval (what ``ZenohTransport`` paces at) lost a put in twenty at load
12 on two cores, five times it still lost some. 100 ms survives a stall of 95 ms, and is still
twice as dense as the paper's 5 Hz loop, which sends a robot's keys every 200 ms."""


class KeyPacer:
    """Spaces puts on each key by :data:`PUT_SPACING_S` (puts on other keys go at once)."""

    def __init__(self, spacing_s: float = PUT_SPACING_S) -> None:
        self.spacing_s = spacing_s
        self._last: dict[str, float] = {}

    def __call__(self, key: str) -> None:
        """Wait until a put on ``key`` may go, and count it as gone now."""
        wait = self._last.get(key, -1e9) + self.spacing_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)  # pacing, not a wait for a condition: the router's limit is on time
        self._last[key] = time.monotonic()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` [s] passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval_s)


CONDITION_BOUND_S = 30.0
"""Bound on a wait for a condition that holds within a second on an idle machine (a log line, a
sample, a restart): the wait ends as soon as it holds, so the bound costs nothing unless the
machine is too loaded to get there sooner, and then it must not be what fails the test."""

MATCH_TIMEOUT_S = 20.0
"""How long a publisher may wait for its subscribers to be known through the router (a loaded
machine takes seconds where an idle one takes milliseconds)."""


def wait_matched(*publishers, timeout_s: float = MATCH_TIMEOUT_S) -> bool:
    """Wait (bounded) until every Zenoh publisher has a matching subscriber: from then on the
    router delivers what it puts, so a test need not guess a settling time."""
    return wait_until(lambda: all(p.matching_status.matching for p in publishers), timeout_s)


def wait_delivering(session, *key_exprs: str, timeout_s: float = MATCH_TIMEOUT_S) -> bool:
    """Wait (bounded) until the router would deliver what ``session`` puts on each key to some
    subscriber (a publisher declared there for the check matches; it is undeclared again).
    Only for keys ``session`` may publish: a denied publisher never matches."""
    publishers = [session.declare_publisher(k) for k in key_exprs]
    try:
        return wait_matched(*publishers, timeout_s=timeout_s)
    finally:
        for p in publishers:
            p.undeclare()


def control_arrives(session, key: str, receiver: Collector, timeout_s: float = MATCH_TIMEOUT_S) -> bool:
    """The positive control of a denial: put one sample on ``key`` from ``session`` (allowed to
    reach ``receiver``'s session), *after* the traffic that must be denied, and wait (bounded)
    until ``receiver`` has it.

    Zenoh delivers the samples of one session that share a priority and a reliability in the
    order they were put, through the router and on to each subscribing session. So once the
    control has arrived, anything the same session put before it on the same way would have
    arrived too, had the router let it through: "nothing else arrived" then means "denied",
    with no sleep and no guess at how long a loaded machine takes. The receiver's subscription
    to ``key`` must be declared after the denied ones (the router handles one session's
    declarations in order, so a publisher that is told of the later one was told of the earlier)."""
    payload = f"{key}#control#{time.monotonic_ns()}".encode()
    time.sleep(PUT_SPACING_S)  # pacing, not a wait: the router's per-key limit drops a put that comes sooner
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    return wait_until(lambda: any(p == payload for _, p in receiver.samples_copy()), timeout_s)


def wait_for_recording(path: Path, ok: Callable[..., bool], timeout_s: float, interval_s: float = 1.0) -> bool:
    """Poll the recording being written at ``path`` (the recorder flushes it about once a second;
    a file without a whole chunk yet counts as not ready) until ``ok(recording)`` or ``timeout_s``."""

    def ready() -> bool:
        try:
            return bool(ok(read_recording(path)))
        except Exception:  # noqa: BLE001 - a file being written may not parse yet: poll again
            return False

    return wait_until(ready, timeout_s, interval_s)


@dataclass
class Collector:
    """A subscriber callback that keeps every sample's key and payload (thread-safe)."""

    samples: list[tuple[str, bytes]] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample) -> None:
        with self._lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def keys(self) -> list[str]:
        with self._lock:
            return [k for k, _ in self.samples]

    def samples_copy(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self.samples)

    def count(self, key: str | None = None) -> int:
        return sum(1 for k in self.keys() if key is None or k == key)

    def wait_for(self, n: int, key: str | None = None, timeout_s: float = MATCH_TIMEOUT_S) -> bool:
        """Wait (bounded) until at least ``n`` samples (on ``key``, if given) have arrived (it
        returns as soon as they have: the bound only matters on a machine too loaded to deliver sooner)."""
        return wait_until(lambda: self.count(key) >= n, timeout_s)


class Process:
    """A subprocess with its combined stdout/stderr in a log file."""

    def __init__(self, args: list[str], log_path: Path, env: dict | None = None):
        self.args = args
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.popen = subprocess.Popen(
            args, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO, env=env or child_env(), start_new_session=True
        )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log_text(self) -> str:
        """Everything the process has written so far."""
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout_s: float) -> bool:
        """Wait (bounded) until ``text`` appears in the log, or the process exits."""
        return (
            wait_until(lambda: text in self.log_text() or self.popen.poll() is not None, timeout_s)
            and text in self.log_text()
        )

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Send ``sig``, wait up to ``timeout_s``, then SIGKILL; returns the exit status."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout_s)
        self._log.close()
        return self.popen.returncode


def child_env() -> dict:
    """This environment with the repository on PYTHONPATH (for subprocesses)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def up_argv(run_dir: Path, record: Path, *args: str, scenario: Path | None = None) -> list[str]:
    """``phalanx up`` (of ``scenario``, else the default square) in ``run_dir`` on a free port,
    recording ``record`` without scans; ``args`` are more of up's options."""
    return [
        sys.executable,
        "-m",
        "phalanx",
        "up",
        *([] if scenario is None else [str(scenario)]),
        *args,
        "--port",
        str(free_port()),
        "--run-dir",
        str(run_dir),
        "--record",
        str(record),
        "--no-scans",
    ]


def spawn(verb: str, *args: str, log_path: Path) -> Process:
    """Start ``phalanx <verb> <args>`` with this interpreter; its output goes to ``log_path``."""
    return Process([sys.executable, "-m", "phalanx", *verb.split(), *args], log_path)


@dataclass
class RouterProcess:
    """A running router subprocess of ``run_dir``."""

    run_dir: RunDir
    process: Process

    @property
    def endpoint(self) -> str:
        return self.run_dir.endpoint

    def log_text(self) -> str:
        return self.process.log_text()

    def stop(self, sig: int = signal.SIGINT) -> int:
        return self.process.stop(sig)


def estimates_against_truth(rec, scenario, t_from: float, t_to: float) -> list[tuple[int, int, float, float]]:
    """``(me, other, mu_hat, mu_true)`` [m] for every edge end that estimates: robot ``me``'s
    estimate of edge me-other averaged over the log (wall) times in (``t_from``, ``t_to``) [s],
    and what ``me`` truly reads on it beyond the true distance minus what ``other`` reads (each
    one's bias plus its scale error times the distance)."""
    robots = {r.id: r for r in scenario.robots}
    out = []
    for (a, b), (est_a, est_b), d in zip(scenario.edges, scenario.estimates, scenario.distances_m):
        for me, other, est in ((a, b, est_a), (b, a, est_b)):
            if not est:
                continue
            tel = rec.telemetry[me]
            t = tel.log_time_ns / 1e9
            mu_hat = float(np.nanmean(tel.muhat[(t > t_from) & (t < t_to), tel.column(other)]))
            mu_true = (robots[me].range_bias_m + robots[me].range_scale_error * d) - (
                robots[other].range_bias_m + robots[other].range_scale_error * d
            )
            out.append((me, other, mu_hat, mu_true))
    return out
