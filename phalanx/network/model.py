"""The network model as a transport decorator: the loops never know it is there.

:class:`NetworkTransport` wraps any :class:`~phalanx.wire.transport.Transport` (the simulator's
in-memory bus, or a process's Zenoh transport) and applies a :class:`~phalanx.scenario.network.NetworkSpec`
to what is *published* through it: each message of a modelled channel is lost, or delivered
(possibly twice) after its delay. It is also a loop (:mod:`phalanx.loop`): held messages are
delivered when the host's scheduler wakes it, on the host's timebase, so a delay is simulated
seconds in ``phalanx sim`` and wall seconds under ``phalanx up``, with the same code.

A message whose delivery is due at once (no delay, nothing held ahead of it on its key) is
handed on inside :meth:`NetworkTransport.publish`, exactly as without the model: an all-zero
section changes nothing, byte for byte and instant for instant.

Every key is a link with its own random stream, seeded from ``(seed, key)``, so a key's fate
does not depend on how much traffic other keys carry, and the same key sees the same draws in
both run modes.
"""

from __future__ import annotations

import heapq
import math
import threading
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from phalanx.clock import Clock, Timebase
from phalanx.loop import Loop
from phalanx.scenario.network import CHANNEL_OF_KIND, ChannelSpec, NetworkSpec
from phalanx.wire import keys
from phalanx.wire.transport import Handler, Transport

_NORMAL = NormalDist()
_TINY = 1e-12


def delay_sampler(spec: ChannelSpec) -> Callable[[float], float]:
    """``f(u) -> delay [s]`` for a uniform draw ``u`` in [0, 1): the inverse CDF of the channel's
    delay distribution (normal cut at 0; lognormal parametrised by the delay's mean and std)."""
    mean, spread = spec.delay_s, spec.delay_spread_s
    if spec.delay == "constant" or spread == 0:
        return lambda u: mean
    if spec.delay == "uniform":
        return lambda u: max(0.0, mean + spread * (2.0 * u - 1.0))
    if spec.delay == "normal":
        return lambda u: max(0.0, mean + spread * _NORMAL.inv_cdf(min(max(u, _TINY), 1.0 - _TINY)))
    if mean <= 0:  # a lognormal delay with mean 0 is no delay
        return lambda u: 0.0
    sigma = math.sqrt(math.log1p((spread / mean) ** 2))
    mu = math.log(mean) - sigma * sigma / 2.0
    return lambda u: math.exp(mu + sigma * _NORMAL.inv_cdf(min(max(u, _TINY), 1.0 - _TINY)))


@dataclass
class LinkStats:
    """What one channel's links did: messages sent, lost (independent, in bursts), duplicated,
    reordered, and the delay applied [s] (sum, for the mean)."""

    sent: int = 0
    lost: int = 0
    burst_lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    delay_sum_s: float = 0.0
    delivered: int = 0


@dataclass
class _Link:
    """One key's link: its random stream, Gilbert-Elliott state and when its last message arrives."""

    spec: ChannelSpec
    rng: np.random.Generator
    sample_delay: Callable[[float], float]
    stats: LinkStats
    bad: bool = False
    last_due: float = -math.inf
    held: int = 0

    def fates(self, now: float) -> tuple[list[float], bool]:
        """The arrival times [s; timebase] of this message's copies (empty: lost) and whether
        it was reordered. Every message draws the same numbers, whatever happens to it."""
        s = self.spec
        u = self.rng.random(7)
        self.stats.sent += 1
        self.bad = (u[0] >= s.burst_exit) if self.bad else (u[0] < s.burst_enter)
        if self.bad and u[1] < s.burst_loss:
            self.stats.burst_lost += 1
            self.stats.lost += 1
            return [], False
        if u[2] < s.loss:
            self.stats.lost += 1
            return [], False
        sample = self.sample_delay
        copies = 2 if u[3] < s.duplicate else 1
        reordered = bool(u[4] < s.reorder)
        times = []
        for k in range(copies):
            delay = sample(float(u[5 + k]))
            self.stats.delay_sum_s += delay
            if reordered:
                times.append(now + delay + s.reorder_delay_s)
            else:
                due = max(now + delay, self.last_due)
                self.last_due = due
                times.append(due)
        if copies == 2:
            self.stats.duplicated += 1
        if reordered:
            self.stats.reordered += 1
        return times, reordered


@dataclass(order=True)
class _Held:
    due: float
    order: int
    key: str = field(compare=False)
    payload: bytes = field(compare=False)


class NetworkTransport:
    """``inner`` seen through ``spec``: a :class:`~phalanx.wire.transport.Transport` and a
    :class:`~phalanx.loop.Loop` on ``clock`` (the host's timebase without offset or skew).

    ``subscribe`` goes straight to ``inner`` (the model acts where a message is sent: a
    subscriber's handler runs at the arrival time, on the host's thread that delivers it).
    ``stats`` counts per channel what was sent, lost, doubled and reordered.
    """

    priority = -1  # a delivery due at an instant comes before the loops woken then
    reactive = True  # a publish can move next_wake() earlier

    def __init__(self, inner: Transport, spec: NetworkSpec, clock: Clock, seed: int):
        self.inner = inner
        self.spec = spec
        self.clock = clock
        self.seed = int(spec.seed if spec.seed is not None else seed)
        self.stats: dict[str, LinkStats] = {}
        self._channels = {kind: spec.channel(name) for kind, name in CHANNEL_OF_KIND.items()}
        self._links: dict[str, _Link | None] = {}
        self._held: list[_Held] = []
        self._order = 0
        self._lock = threading.Lock()

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        self.inner.subscribe(key_expr, handler)

    def _link(self, key: str) -> _Link | None:
        try:
            kind = keys.parse(key)[1]
        except ValueError:
            kind = ""
        spec = self._channels.get(kind)
        if spec is None or spec.ideal:
            return None
        name = CHANNEL_OF_KIND[kind]
        stats = self.stats.setdefault(name, LinkStats())
        rng = np.random.default_rng([self.seed, zlib.crc32(key.encode())])
        return _Link(spec, rng, delay_sampler(spec), stats)

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:  # publishers on several threads (a process shell's) share the links
            if key in self._links:
                link = self._links[key]
            else:
                link = self._links[key] = self._link(key)
        if link is None:
            self.inner.publish(key, payload)
            return
        with self._lock:
            now = self.clock.now()
            times, reordered = link.fates(now)
            now_copies = 0
            for due in times:
                if due <= now and not reordered and link.held == 0:
                    now_copies += 1
                    continue
                link.held += 1
                self._order += 1
                heapq.heappush(self._held, _Held(due, self._order, key, payload))
        for _ in range(now_copies):
            link.stats.delivered += 1
            self.inner.publish(key, payload)

    # ------------------------------------------------------------ the loop

    def next_wake(self) -> float:
        with self._lock:
            return self._held[0].due if self._held else math.inf

    def wake(self) -> None:
        """Deliver every held message that is due, in order of arrival."""
        now = self.clock.now()
        while True:
            with self._lock:
                if not self._held or self._held[0].due > now:
                    return
                held = heapq.heappop(self._held)
                link = self._links[held.key]
                if link is not None:  # always: only modelled keys are held
                    link.held -= 1
                    link.stats.delivered += 1
            self.inner.publish(held.key, held.payload)

    @property
    def pending(self) -> int:
        """Messages held, not yet delivered."""
        with self._lock:
            return len(self._held)


def with_network(
    transport: Transport, spec: NetworkSpec | None, timebase: Timebase, seed: int
) -> tuple[Transport, list[Loop]]:
    """``transport`` under the network model ``spec`` on ``timebase``, and the loops to host
    beside the process's own (the model's deliveries); without a model (``None``), ``transport``
    itself and no loops. An all-zero model is applied too (and hands every message on at once).

    The one helper every host calls: the simulator on its in-memory bus and simulated time, the
    world, agent and keeper processes on their Zenoh transport and wall time.
    """
    if spec is None:
        return transport, []
    network = NetworkTransport(transport, spec, Clock(timebase), seed)
    return network, [network]


class NetworkedTransports:
    """One :class:`NetworkTransport` per inner transport, for a host that hands several roles
    their transports (the simulator: :func:`phalanx.build.build_lockstep`'s ``transport_for``);
    :attr:`loops` are the models to host. Without a model, :meth:`wrap` returns its argument."""

    def __init__(self, spec: NetworkSpec | None, timebase: Timebase, seed: int):
        self.spec = spec
        self.timebase = timebase
        self.seed = seed
        self.loops: list[NetworkTransport] = []
        self._wrapped: dict[int, NetworkTransport] = {}

    def wrap(self, transport: Transport) -> Transport:
        if self.spec is None:
            return transport
        network = self._wrapped.get(id(transport))
        if network is None:
            network = self._wrapped[id(transport)] = NetworkTransport(
                transport, self.spec, Clock(self.timebase), self.seed
            )
            self.loops.append(network)
        return network


def network_stats(loops: Sequence[object]) -> dict[str, LinkStats]:
    """The per-channel :class:`LinkStats` of the network models among ``loops`` (summed)."""
    out: dict[str, LinkStats] = {}
    for loop in loops:
        if isinstance(loop, NetworkTransport):
            for name, s in loop.stats.items():
                acc = out.setdefault(name, LinkStats())
                for f in ("sent", "lost", "burst_lost", "duplicated", "reordered", "delivered"):
                    setattr(acc, f, getattr(acc, f) + getattr(s, f))
                acc.delay_sum_s += s.delay_sum_s
    return out
