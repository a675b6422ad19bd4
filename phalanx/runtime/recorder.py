"""The recorder process: every message of a fleet, decoded and validated, into one MCAP file.

It connects as user ``recorder`` (read-only by the ACL), subscribes each key kind of the fleet
(:func:`phalanx.wire.keys.record_key_exprs`) with a callback that only copies the sample
into a bounded queue, and a writer thread decodes with :func:`phalanx.wire.codec.any_decoder`
and writes with :class:`phalanx.recording.McapRecorder` (log time = wall time at receipt [ns]).
The file is flushed about once a second, so a crash loses at most about a second; a normal
stop (SIGINT, SIGTERM, ``stop`` event) finishes the file. If the writer falls behind by more
than the queue, new samples are dropped and counted (``overflow``); Zenoh is never stalled.

Log lines::

    recorder writing /tmp/run/run.mcap fleet=paper
    recorder progress received=1204 written=1204 dropped=0 overflow=0
    recorder stopped received=5120 written=5119 dropped=1 overflow=0 path=/tmp/run/run.mcap
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from phalanx.errors import InputError
from phalanx.recording import McapRecorder
from phalanx.runtime.lifecycle import POLL_S as _POLL_S, install_stop_signals, restore_signals, wait_for_stop
from phalanx.wire import codec, keys
from phalanx.wire import session as wire_session

log = logging.getLogger("phalanx.recorder")

QUEUE_SIZE = 65536
"""Samples buffered between Zenoh and the writer thread (~45 s of a 4-robot fleet)."""

FLUSH_INTERVAL_S = 1.0
PROGRESS_INTERVAL_S = 10.0


@dataclass
class RecorderStats:
    """What the recorder did: samples received, messages written, decode drops by reason,
    samples lost to a full queue, and write errors."""

    received: int = 0
    written: int = 0
    overflow: int = 0
    write_errors: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def line(self) -> str:
        """``received=.. written=.. dropped=.. overflow=..`` for log lines."""
        return (f"received={self.received} written={self.written} dropped={sum(self.dropped.values())} "
                f"overflow={self.overflow}")


class Recorder:
    """Records fleet ``fleet`` from an open ``session`` into ``path``.

    ``writer_factory(path, fleet)`` returns the MCAP writer (default
    :class:`phalanx.recording.McapRecorder`; tests may pass a stand-in with ``write(key, msg,
    log_time_ns)``, ``flush()`` and ``close()``). ``time_ns`` gives the log time of a sample
    [ns; wall time]. Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(self, session: zenoh.Session, fleet: str, path: str | Path, *,
                 writer_factory: Callable[[Path, str], Any] | None = None, queue_size: int = QUEUE_SIZE,
                 include_scans: bool = True, time_ns: Callable[[], int] = time.time_ns,
                 flush_interval_s: float = FLUSH_INTERVAL_S):
        if queue_size < 1:
            raise InputError(f"recorder queue size {queue_size} must be >= 1")
        self.session = session
        self.fleet = fleet
        self.path = Path(path)
        self.stats = RecorderStats()
        self._writer_factory = writer_factory
        self._include_scans = include_scans
        self._time_ns = time_ns
        self._flush_interval_s = flush_interval_s
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._decoder = codec.any_decoder(fleet)
        self._subscribers: list = []
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._writer: Any = None
        self._last_overflow_log = -1e9

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _make_writer(self) -> Any:
        if self._writer_factory is not None:
            return self._writer_factory(self.path, self.fleet)
        return McapRecorder(self.path, self.fleet, include_scans=self._include_scans,
                            flush_interval_s=self._flush_interval_s)

    def start(self) -> None:
        """Open the file, start the writer thread, then subscribe."""
        if self._thread is not None:
            return
        self._writer = self._make_writer()
        self._thread = threading.Thread(target=self._run, name="phalanx-recorder-writer", daemon=True)
        self._thread.start()
        for key in keys.record_key_exprs(self.fleet):
            self._subscribers.append(self.session.declare_subscriber(key, self._on_sample))
        log.info("recorder writing %s fleet=%s", self.path, self.fleet)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on Zenoh's callback thread: copy and hand over, never block.
        try:
            item = (str(sample.key_expr), sample.payload.to_bytes(), self._time_ns())
        except Exception:  # noqa: BLE001 - never raise into Zenoh
            self.stats.write_errors += 1
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.overflow += 1
            now = time.monotonic()
            if now - self._last_overflow_log >= codec.LOG_INTERVAL_S:
                self._last_overflow_log = now
                log.warning("recorder queue full overflow=%d (writer too slow)", self.stats.overflow)

    def _run(self) -> None:
        last_flush = time.monotonic()
        last_progress = last_flush
        unflushed = 0
        while True:
            try:
                key, payload, t_ns = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                if self._closing.is_set():
                    return
                now = time.monotonic()
                if unflushed and now - last_flush >= min(self._flush_interval_s, _POLL_S):
                    self._flush()
                    unflushed, last_flush = 0, now
                continue
            self.stats.received += 1
            msg = self._decoder.decode(key, payload)
            if msg is not None:
                try:
                    if self._writer.write(key, msg, log_time_ns=t_ns) is not False:
                        self.stats.written += 1
                        unflushed += 1
                except Exception as exc:  # noqa: BLE001 - a bad message must not end the recording
                    self.stats.write_errors += 1
                    if self.stats.write_errors <= 5:
                        log.warning("recorder write failed key=%s error=%s", key, exc)
            now = time.monotonic()
            if unflushed and now - last_flush >= self._flush_interval_s:
                self._flush()
                unflushed, last_flush = 0, now
            if now - last_progress >= PROGRESS_INTERVAL_S:
                last_progress = now
                self.stats.dropped = dict(self._decoder.stats.counts)
                log.info("recorder progress %s", self.stats.line())

    def _flush(self) -> None:
        try:
            self._writer.flush()
        except Exception as exc:  # noqa: BLE001
            self.stats.write_errors += 1
            log.warning("recorder flush failed error=%s", exc)

    def stop(self, timeout_s: float = 10.0) -> RecorderStats:
        """Unsubscribe, write what is queued, finish the file. Idempotent; returns the stats."""
        if self._thread is None:
            return self.stats
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed: nothing more can arrive
        self._subscribers.clear()
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("recorder writer did not finish within %.1f s; closing the file anyway", timeout_s)
        self._thread = None
        self._writer.close()
        self.stats.dropped = dict(self._decoder.stats.counts)
        log.info("recorder stopped %s path=%s", self.stats.line(), self.path)
        return self.stats


def run_recorder(credentials_file: str | Path, path: str | Path, *, endpoint: str | None = None,
                 stop: threading.Event | None = None, duration_s: float | None = None,
                 include_scans: bool = True, connect_timeout_ms: int = 0) -> RecorderStats:
    """Record until ``stop`` is set, ``duration_s`` [s] has passed, or SIGINT/SIGTERM.

    ``credentials_file``: the recorder's credentials (its fleet and router endpoint are read
    from it; ``endpoint`` overrides the latter). Returns the final stats.
    """
    creds = wire_session.load_credentials(credentials_file)
    if creds.user != wire_session.RECORDER:
        log.warning("recorder running as user %s; the ACL lets only %s read the whole fleet",
                    creds.user, wire_session.RECORDER)
    stop = stop or threading.Event()
    previous = install_stop_signals(stop, "recorder")
    try:
        with wire_session.open_client(credentials_file, endpoint, connect_timeout_ms) as session:
            with Recorder(session, creds.fleet, path, include_scans=include_scans) as recorder:
                wait_for_stop(stop, duration_s)
            return recorder.stats
    finally:
        restore_signals(previous)
