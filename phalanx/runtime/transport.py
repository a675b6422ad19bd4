"""The real transport: a loop's publish and subscribe over one Zenoh session.

Every loop (:mod:`phalanx.loop`) takes a :class:`phalanx.wire.transport.Transport`; this one
declares one publisher per key on first use and one callback subscriber per key expression.
Callbacks run on Zenoh's thread and only copy the sample into the loop's inbox; an exception in
a handler is logged (at a limited rate) and never reaches Zenoh. Puts carry ``source_info``
(the publisher's id and a sequence number), so an audit can tell who sent every sample.

Congestion control per key kind: ``op`` blocks (an operator's command must not be dropped
locally), and so do ``truth`` and ``world/meta`` (the record of the run: a flood on another key
cost the recorder one truth sample in 180 when they dropped); everything else drops under congestion, and ``scan`` and ``cmd`` are sent express
(no batching: they are on the control path). Priority per key kind: ``truth`` and
``world/meta`` one step above the rest (:func:`publisher_priority`).

Puts on one key are paced to the router's per-key rate limit
(:data:`~phalanx.runtime.session.ROBOT_KEY_RATE_LIMIT_HZ`): the router drops a put that comes
sooner than that after the one before, and the one dropped would be the newest (a teleop's
stop right after its last key), so a put that would come too soon waits out the rest of the
interval instead (twice the router's, :data:`PACE_MARGIN`: at most 10 ms; only bursts wait).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from phalanx.runtime.session import ROBOT_KEY_RATE_LIMIT_HZ
from phalanx.wire import keys
from phalanx.wire.transport import Handler

log = logging.getLogger("phalanx.transport")

_EXPRESS = ("scan", "cmd")
PACE_MARGIN = 2.0
"""Puts on one key are spaced this many times the router's per-key interval: the router times
their arrival, and two puts spaced exactly at the limit can reach it closer together (measured:
a burst of 20 paced at exactly 5 ms lost 2 at the router)."""
_BLOCKING = ("op", "truth", "world/meta")
_HIGH_PRIORITY = ("truth", "world/meta")


def publisher_priority(key: str) -> zenoh.Priority:
    """The Zenoh priority to publish ``key`` with: ``truth`` and ``world/meta`` at ``DATA_HIGH``,
    every per-robot key at the default ``DATA``.

    The router keeps one transmit queue per priority and link, and drops ``DATA`` samples when a
    link is congested. The recorder's link carries every key, so a flood on one per-robot key
    (``op/2`` at ~800k puts/s) dropped most of the world's truth on its way to the recorder
    (measured: 67 of 180 arrived); one step up, truth and world/meta arrived whole.
    """
    try:
        kind = keys.parse(key)[1]
    except ValueError:
        kind = ""
    return zenoh.Priority.DATA_HIGH if kind in _HIGH_PRIORITY else zenoh.Priority.DATA


def publisher_options(key: str) -> dict[str, Any]:
    """How :class:`ZenohTransport` declares the publisher of ``key``: congestion control,
    express and priority by its kind (``declare_publisher``'s keyword arguments)."""
    try:
        kind = keys.parse(key)[1]
    except ValueError:
        kind = ""
    congestion = zenoh.CongestionControl.BLOCK if kind in _BLOCKING else zenoh.CongestionControl.DROP
    return {"congestion_control": congestion, "express": kind in _EXPRESS, "priority": publisher_priority(key)}


class ZenohTransport:
    """:class:`phalanx.wire.transport.Transport` over ``session``; :meth:`close` undeclares."""

    def __init__(self, session: zenoh.Session, min_put_interval_s: float | None = None):
        """``min_put_interval_s`` [s]: the least time between two puts on one key (default: the
        router's per-key limit; 0 turns pacing off)."""
        self.session = session
        self.min_put_interval_s = (
            PACE_MARGIN / ROBOT_KEY_RATE_LIMIT_HZ if min_put_interval_s is None else min_put_interval_s
        )
        self._next_put: dict[str, float] = {}  # [s; time.monotonic] the earliest the router takes the next put
        self._pace = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber] = []
        self._sn = 0
        self._last_error_log = -1e9
        self.handler_errors = 0

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key, **publisher_options(key))
        with self._pace:
            wait = self._next_put.get(key, 0.0) - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._next_put[key] = time.monotonic() + self.min_put_interval_s
            self._sn += 1
            pub.put(payload, source_info=zenoh.SourceInfo(pub.id, self._sn))

    def matching(self, key: str) -> bool:
        """Whether the router would deliver a put on ``key`` to some subscriber now (its
        publisher is declared here if it was not)."""
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key, **publisher_options(key))
        return bool(pub.matching_status.matching)  # type: ignore[attr-defined]  # the stub says bool; 1.x returns MatchingStatus

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                handler(str(sample.key_expr), sample.payload.to_bytes())
            except Exception as exc:  # noqa: BLE001 - never raise into Zenoh
                self.handler_errors += 1
                now = time.monotonic()
                if now - self._last_error_log >= 5.0:
                    self._last_error_log = now
                    log.warning(
                        "sample handler failed key=%s error=%s errors=%d", sample.key_expr, exc, self.handler_errors
                    )

        self._subscribers.append(self.session.declare_subscriber(key_expr, on_sample))

    def close(self) -> None:
        """Undeclare every subscriber and publisher (before the session closes)."""
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        self._subscribers.clear()
        self._publishers.clear()

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
