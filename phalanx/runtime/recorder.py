"""The recorder process: every message of a fleet, decoded and validated, into MCAP segments.

It connects as user ``recorder`` (read-only by the ACL) and subscribes each key kind of the
fleet (:data:`phalanx.roles.RECORDER`'s reads) with its own bounded ring
(``zenoh.handlers.RingChannel``): Zenoh fills the rings without running any Python, so a flood
on one key costs the recorder nothing until it is read. A writer thread polls every ring (at
most :data:`MAX_POPS_PER_POLL` samples per ring per poll, every :data:`POLL_S`), admits each
sample against its key's budget (:data:`KEY_BUDGET_HZ` messages per second per key, a token
bucket with one second of burst), decodes it with :func:`phalanx.wire.codec.any_decoder` and
writes it with :class:`phalanx.recording.McapRecorder` (log time = wall time when the writer
takes the sample from its ring [ns]; at most a few ms after receipt).

So a flood on ``op/2`` (or any one key) cannot starve ``truth`` or ``world/meta``: they have
rings of their own, and the flooded key is held to its budget (the excess is counted as
``over_budget`` and never decoded). Per-robot keys of one kind share that kind's ring, so a
flood on ``op/2`` can push ``op/1`` samples out of the ``op`` ring; the other kinds are untouched.

Durability: the file is flushed (a chunk closed and written) about once a second, so a crash
loses at most about a second; a normal stop (SIGINT, SIGTERM, ``stop`` event) finishes the
file. A recorder that finds its output file already there (it was restarted) writes the next
segment instead of overwriting: ``run.mcap``, ``run.001.mcap``, ``run.002.mcap``, ... which
:func:`phalanx.recording.read_recording` reads as one recording. ``phalanx recover`` turns a
crashed segment into a file any MCAP reader opens.

Log lines::

    recorder writing /tmp/run/run.mcap fleet=paper
    recorder progress received=1204 written=1204 dropped=0 overflow=0 over_budget=0
    recorder stopped received=5120 written=5119 dropped=1 overflow=0 over_budget=0 path=/tmp/run/run.mcap
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from phalanx import roles
from phalanx.errors import InputError
from phalanx.recording import McapRecorder
from phalanx.recording.segments import next_segment
from phalanx.runtime import session as runtime_session
from phalanx.runtime.lifecycle import install_stop_signals, restore_signals, wait_for_stop
from phalanx.wire import codec

log = logging.getLogger("phalanx.recorder")

QUEUE_SIZE = 4096
"""Samples each key kind's ring holds between Zenoh and the writer thread (~13 min of one
robot's 5 Hz telemetry; ~3 min of 20 Hz truth). When a ring is full, its oldest sample goes."""

KEY_BUDGET_HZ = 1000.0
"""Messages per second [1/s] the recorder writes for any one key: fifty times the default truth
rate, ten times any rate a scenario plausibly sets. One second's worth may come in a burst; the
rest is counted as ``over_budget`` and dropped unread."""

POLL_S = 0.005
"""How often the writer thread polls the rings [s]."""

MAX_POPS_PER_POLL = 128
"""At most this many samples are taken from one ring per poll (25 600 per second per key kind,
a hundred times a 16-robot fleet's busiest kind), so a flooded ring costs a small, bounded share
of a core and every other ring is visited every poll."""

FLUSH_INTERVAL_S = 1.0
PROGRESS_INTERVAL_S = 10.0


@dataclass
class RecorderStats:
    """What the recorder did: samples received (taken from the rings), messages written, decode
    drops by reason, polls that found a ring backlogged (``overflow``: :data:`MAX_POPS_PER_POLL`
    samples waiting, so the writer is behind and a full ring is dropping its oldest samples),
    samples refused by their key's budget (``over_budget``, per key in ``over_budget_keys``), and
    write errors."""

    received: int = 0
    written: int = 0
    overflow: int = 0
    write_errors: int = 0
    over_budget: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    over_budget_keys: dict[str, int] = field(default_factory=dict)

    def line(self) -> str:
        """``received=.. written=.. dropped=.. overflow=.. over_budget=..`` for log lines."""
        return (
            f"received={self.received} written={self.written} dropped={sum(self.dropped.values())} "
            f"overflow={self.overflow} over_budget={self.over_budget}"
        )


class KeyBudget:
    """Per-key token buckets: each key may pass ``rate_hz`` [1/s] on average, ``burst`` at once.

    ``admit(key, now)`` [now in s, any monotonic clock] takes one token of ``key``'s bucket, or
    returns False when it is empty. Keys are independent: one key's flood spends only its own.
    """

    def __init__(self, rate_hz: float = KEY_BUDGET_HZ, burst: float | None = None):
        if not rate_hz > 0:
            raise InputError(
                f"key budget {rate_hz!r} must be > 0 messages per second; {KEY_BUDGET_HZ:g} is the default"
            )
        self.rate_hz = float(rate_hz)
        self.burst = float(burst if burst is not None else rate_hz)
        self._buckets: dict[str, list[float]] = {}

    def admit(self, key: str, now: float) -> bool:
        bucket = self._buckets.get(key)
        if bucket is None:
            bucket = self._buckets[key] = [self.burst, now]
        tokens = min(self.burst, bucket[0] + (now - bucket[1]) * self.rate_hz)
        bucket[1] = now
        if tokens >= 1.0:
            bucket[0] = tokens - 1.0
            return True
        bucket[0] = tokens
        return False


class Recorder:
    """Records fleet ``fleet`` from an open ``session`` into ``path`` (or its next segment).

    ``writer_factory(path, fleet)`` returns the MCAP writer (default
    :class:`phalanx.recording.McapRecorder`; tests may pass a stand-in with ``write(key, msg,
    log_time_ns)``, ``flush()`` and ``close()``). ``time_ns`` gives the log time of a sample
    [ns; wall time]. ``queue_size`` is each ring's capacity [samples], ``key_budget_hz`` each
    key's budget [messages/s]. If ``path`` exists, the recording goes to the next free segment
    (``run.001.mcap``, ...); :attr:`path` is the file actually written. Use as a context
    manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        path: str | Path,
        *,
        writer_factory: Callable[[Path, str], Any] | None = None,
        queue_size: int = QUEUE_SIZE,
        include_scans: bool = True,
        time_ns: Callable[[], int] = time.time_ns,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        key_budget_hz: float = KEY_BUDGET_HZ,
    ):
        if queue_size < 1:
            raise InputError(f"recorder queue size {queue_size} must be >= 1")
        self.session = session
        self.fleet = fleet
        self.requested_path = Path(path)
        self.path = self.requested_path
        self.stats = RecorderStats()
        self._writer_factory = writer_factory
        self._include_scans = include_scans
        self._time_ns = time_ns
        self._flush_interval_s = flush_interval_s
        self._queue_size = queue_size
        self._budget = KeyBudget(key_budget_hz)
        self._decoder = codec.any_decoder(fleet)
        self._subscribers: list = []
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._writer: Any = None
        self._last_budget_log = -1e9

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _make_writer(self) -> Any:
        if self._writer_factory is not None:
            return self._writer_factory(self.path, self.fleet)
        return McapRecorder(
            self.path,
            self.fleet,
            include_scans=self._include_scans,
            flush_interval_s=self._flush_interval_s,
            foxglove=True,
        )

    def start(self) -> None:
        """Open the file (the next segment if it exists), subscribe, start the writer thread."""
        if self._thread is not None:
            return
        self.path = next_segment(self.requested_path)
        if self.path != self.requested_path:
            log.info("recorder found %s; writing the next segment %s", self.requested_path, self.path.name)
        self._writer = self._make_writer()
        for key in roles.RECORDER.read_exprs(self.fleet):
            self._subscribers.append(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(self._queue_size)))
        self._thread = threading.Thread(target=self._run, name="phalanx-recorder-writer", daemon=True)
        self._thread.start()
        log.info("recorder writing %s fleet=%s", self.path, self.fleet)

    def _take(self, subscriber) -> int:
        """Write what one ring holds (at most MAX_POPS_PER_POLL samples); returns how many were taken."""
        taken = 0
        while taken < MAX_POPS_PER_POLL:
            try:
                sample = subscriber.try_recv()
            except zenoh.ZError:  # undeclared while stopping: nothing more will come
                break
            if sample is None:
                break
            taken += 1
            self._handle(str(sample.key_expr), sample, self._time_ns(), time.monotonic())
        if taken >= MAX_POPS_PER_POLL:
            self.stats.overflow += 1
        return taken

    def _handle(self, key: str, sample, t_ns: int, now: float) -> None:
        self.stats.received += 1
        if not self._budget.admit(key, now):
            self.stats.over_budget += 1
            self.stats.over_budget_keys[key] = self.stats.over_budget_keys.get(key, 0) + 1
            if now - self._last_budget_log >= codec.LOG_INTERVAL_S:
                self._last_budget_log = now
                log.warning(
                    "recorder key over budget key=%s over_budget=%d (more than %g messages/s)",
                    key,
                    self.stats.over_budget_keys[key],
                    self._budget.rate_hz,
                )
            return
        try:
            payload = sample.payload.to_bytes()
        except Exception:  # noqa: BLE001 - a sample we cannot read is a write error, not a crash
            self.stats.write_errors += 1
            return
        msg = self._decoder.decode(key, payload)
        if msg is None:
            return
        try:
            if self._writer.write(key, msg, log_time_ns=t_ns) is not False:
                self.stats.written += 1
        except Exception as exc:  # noqa: BLE001 - a bad message must not end the recording
            self.stats.write_errors += 1
            if self.stats.write_errors <= 5:
                log.warning("recorder write failed key=%s error=%s", key, exc)

    def _run(self) -> None:
        last_flush = last_progress = time.monotonic()
        written_at_flush = 0
        while True:
            closing = self._closing.is_set()  # read before the last drain: nothing is left behind
            for sub in list(self._subscribers):
                self._take(sub)
            now = time.monotonic()
            if self.stats.written != written_at_flush and now - last_flush >= self._flush_interval_s:
                self._flush()
                written_at_flush, last_flush = self.stats.written, now
            if now - last_progress >= PROGRESS_INTERVAL_S:
                last_progress = now
                self.stats.dropped = dict(self._decoder.stats.counts)
                log.info("recorder progress %s", self.stats.line())
            if closing:  # one last pass after the stop request (a flood must not keep it going)
                return
            time.sleep(POLL_S)

    def _flush(self) -> None:
        try:
            self._writer.flush()
        except Exception as exc:  # noqa: BLE001
            self.stats.write_errors += 1
            log.warning("recorder flush failed error=%s", exc)

    def stop(self, timeout_s: float = 10.0) -> RecorderStats:
        """Write what the rings hold, unsubscribe, finish the file. Idempotent; returns the stats."""
        if self._thread is None:
            return self.stats
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("recorder writer did not finish within %.1f s; closing the file anyway", timeout_s)
        self._thread = None
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed: nothing more can arrive
        self._subscribers.clear()
        self._writer.close()
        self.stats.dropped = dict(self._decoder.stats.counts)
        log.info("recorder stopped %s path=%s", self.stats.line(), self.path)
        return self.stats


def run_recorder(
    credentials_file: str | Path,
    path: str | Path,
    *,
    endpoint: str | None = None,
    stop: threading.Event | None = None,
    duration_s: float | None = None,
    include_scans: bool = True,
    connect_timeout_ms: int = 0,
) -> RecorderStats:
    """Record until ``stop`` is set, ``duration_s`` [s] has passed, or SIGINT/SIGTERM.

    ``credentials_file``: the recorder's credentials (its fleet and router endpoint are read
    from it; ``endpoint`` overrides the latter). Returns the final stats.
    """
    creds = runtime_session.load_credentials(credentials_file)
    if creds.user != runtime_session.RECORDER:
        log.warning(
            "recorder running as user %s; the ACL lets only %s read the whole fleet",
            creds.user,
            runtime_session.RECORDER,
        )
    stop = stop or threading.Event()
    previous = install_stop_signals(stop, "recorder")
    try:
        with runtime_session.open_client(credentials_file, endpoint, connect_timeout_ms) as session:
            with Recorder(session, creds.fleet, path, include_scans=include_scans) as recorder:
                wait_for_stop(stop, duration_s)
            return recorder.stats
    finally:
        restore_signals(previous)
