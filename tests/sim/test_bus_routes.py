"""The in-memory bus delivers to literal and wildcard subscriptions alike, in subscription order."""

from __future__ import annotations

from phalanx.sim.bus import InMemoryBus


def test_literal_and_wildcard_subscribers_get_a_key_in_the_order_they_subscribed():
    bus = InMemoryBus()
    got: list[str] = []
    bus.subscribe("phalanx/f/scan/*", lambda k, p: got.append("wild-1"))
    bus.subscribe("phalanx/f/scan/2", lambda k, p: got.append("literal"))
    bus.subscribe("phalanx/**", lambda k, p: got.append("all"))
    bus.subscribe("phalanx/f/scan/3", lambda k, p: got.append("other"))
    bus.publish("phalanx/f/scan/2", b"x")
    assert got == ["wild-1", "literal", "all"]
    got.clear()
    bus.subscribe("phalanx/f/scan/2", lambda k, p: got.append("late"))  # a new subscriber is routed to at once
    bus.publish("phalanx/f/scan/2", b"x")
    assert got == ["wild-1", "literal", "all", "late"]
    assert bus.published == {"phalanx/f/scan/2": 2}
