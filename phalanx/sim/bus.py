"""The in-memory bus: the simulator's transport, with the wire's semantics.

Loops publish encoded bytes and receive bytes that their validating decoders decode, exactly
as over Zenoh; delivery is synchronous, in subscription order, on the publisher's thread. Key
expressions match as Zenoh's do for the forms Phalanx uses: a literal chunk, ``*`` (one chunk)
and ``**`` (any number of chunks).
"""

from __future__ import annotations

from phalanx.wire.transport import Handler


def _matches(pattern: tuple[str, ...], key: tuple[str, ...]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_matches(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _matches(rest, key[1:])


class InMemoryBus:
    """Publish/subscribe in one process. ``published`` counts samples per key."""

    def __init__(self) -> None:
        self._subscriptions: list[tuple[tuple[str, ...], Handler]] = []
        self._routes: dict[str, list[Handler]] = {}
        self.published: dict[str, int] = {}

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        self._subscriptions.append((tuple(key_expr.split("/")), handler))
        self._routes.clear()

    def publish(self, key: str, payload: bytes) -> None:
        handlers = self._routes.get(key)
        if handlers is None:
            chunks = tuple(key.split("/"))
            handlers = self._routes[key] = [h for p, h in self._subscriptions if _matches(p, chunks)]
        self.published[key] = self.published.get(key, 0) + 1
        for handler in handlers:
            handler(key, payload)
