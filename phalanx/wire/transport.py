"""What a loop needs from the wire, in both run modes: publish bytes, subscribe to keys.

Loops encode with :func:`phalanx.wire.codec.encode`, publish the bytes on a key from
:mod:`phalanx.wire.keys`, and decode what they receive with a validating decoder, exactly as on
the wire. :class:`phalanx.runtime.transport.ZenohTransport` is the real one (a Zenoh session);
:class:`phalanx.sim.bus.InMemoryBus` delivers in the same process, synchronously. Handlers may
run on another thread (Zenoh's): they only copy the sample into an inbox
(:class:`NewestSample`, :class:`Mailbox`) that the loop drains on its own thread.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Protocol

Handler = Callable[[str, bytes], None]
"""``handler(key, payload)``: one sample, its full key expression and raw bytes."""


class Transport(Protocol):
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key`` (a full key expression); never blocks for long."""
        ...

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        """Call ``handler`` for every sample on ``key_expr`` (``*`` matches one key chunk)."""
        ...


class NewestSample:
    """A one-slot inbox that keeps only the newest sample and when it arrived.

    ``clock()`` gives the arrival time [s; the receiving loop's clock]. A loop that takes one
    sample per tick never works through a backlog of stale ones.
    """

    def __init__(self, clock: Callable[[], float]):
        self._clock = clock
        self._lock = threading.Lock()
        self._item: tuple[str, bytes, float] | None = None

    def put(self, key: str, payload: bytes) -> None:
        item = (key, payload, self._clock())
        with self._lock:
            self._item = item

    def take(self) -> tuple[str, bytes, float] | None:
        """``(key, payload, arrival time)`` of the newest sample since the last take, or None."""
        with self._lock:
            item, self._item = self._item, None
        return item


class Mailbox:
    """A bounded FIFO inbox: keeps the latest ``capacity`` samples, counts what it had to drop."""

    def __init__(self, capacity: int = 64):
        self._items: deque[tuple[str, bytes]] = deque()
        self._capacity = capacity
        self._lock = threading.Lock()
        self.overflow = 0

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.overflow += 1
            self._items.append((key, payload))

    def drain(self) -> list[tuple[str, bytes]]:
        """Every sample waiting, oldest first."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items
