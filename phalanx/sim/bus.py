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
    """Publish/subscribe in one process. ``published`` counts samples per key.

    A key's handlers are found once, on its first publish, and kept: literal key expressions
    (most of a fleet's: each agent's ``scan/K``) by a dictionary, those with wildcards by
    matching, so a fleet of n robots does not cost n keys times n subscriptions.
    """

    def __init__(self) -> None:
        self._count = 0
        self._literal: dict[str, list[tuple[int, Handler]]] = {}
        self._wild: list[tuple[int, tuple[str, ...], Handler]] = []
        self._routes: dict[str, list[Handler]] = {}
        self.published: dict[str, int] = {}

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        chunks = tuple(key_expr.split("/"))
        if "*" in key_expr:
            self._wild.append((self._count, chunks, handler))
        else:
            self._literal.setdefault(key_expr, []).append((self._count, handler))
        self._count += 1
        self._routes.clear()

    def publish(self, key: str, payload: bytes) -> None:
        handlers = self._routes.get(key)
        if handlers is None:
            chunks = tuple(key.split("/"))
            found = self._literal.get(key, []) + [(k, h) for k, p, h in self._wild if _matches(p, chunks)]
            found.sort(key=lambda item: item[0])  # in subscription order
            handlers = self._routes[key] = [h for _, h in found]
        self.published[key] = self.published.get(key, 0) + 1
        for handler in handlers:
            handler(key, payload)
