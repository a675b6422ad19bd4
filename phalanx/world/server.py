"""The world server: the world model run in real time on its own clock, over Zenoh.

:class:`WorldServer` owns the loop and knows nothing of Zenoh: it takes a ``publish(key,
payload)`` callback, a clock (``now()`` / ``sleep_until(t)`` [s; the world's own monotonic
clock]) and a decoder, so tests drive it with an in-memory bus and a simulated clock. Commands
arrive through :meth:`WorldServer.receive` from any thread (the subscriber's) and are applied
from the next physics tick on; the loop itself never waits for an agent, so a slow, missing or
misbehaving agent cannot slow the world down (its robot just stops when the motor watchdog
fires). :func:`serve` is the process shell (``phalanx world SCENARIO``).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import msgspec
import numpy as np

from phalanx.wire import keys
from phalanx.wire.messages import Truth, VelocityCommand

log = logging.getLogger("phalanx.world")

Publish = Callable[[str, bytes], None]


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class MonotonicClock:
    """The world's own clock: seconds of ``time.monotonic()`` since construction."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


@dataclass
class WorldStats:
    """What the loop did, for its stop line and for tests."""

    steps: int = 0
    late_steps: int = 0
    max_lag_s: float = 0.0
    scans: int = 0
    truths: int = 0
    commands: int = 0
    dropped: int = 0
    commands_by_robot: dict[int, int] = field(default_factory=dict)


class WorldServer:
    """Runs ``world`` at its physics rate on ``clock`` and publishes what it produces.

    ``world`` follows :class:`phalanx.world.model.World`; ``decoder`` has ``decode(key,
    payload) -> message | None``; ``encode(msg) -> bytes``. Each finished scan goes out on
    ``scan/<robot>`` only; ``truth`` at ``truth_rate_hz`` and ``world/meta`` every
    ``meta_period_s`` [s] are for the recorder.
    """

    def __init__(
        self,
        world,
        fleet: str,
        robots: list[int],
        publish: Publish,
        clock: Clock,
        decoder,
        encode: Callable[[object], bytes],
        *,
        physics_rate_hz: float,
        truth_rate_hz: float,
        meta_period_s: float = 5.0,
    ):
        self.world = world
        self.fleet = fleet
        self.robots = set(robots)
        self.publish = publish
        self.clock = clock
        self.decoder = decoder
        self.encode = encode
        self.dt = 1.0 / physics_rate_hz
        self.truth_period = 1.0 / truth_rate_hz
        self.meta_period = meta_period_s
        self.stats = WorldStats()
        self._lock = threading.Lock()
        self._pending: dict[int, VelocityCommand] = {}
        self._scan_keys = {r: keys.scan(fleet, r) for r in robots}
        self._truth_key = keys.truth(fleet)
        self._meta_key = keys.world_meta(fleet)
        self._next_truth = 0.0
        self._next_meta = 0.0
        self._extra_dropped = 0

    # ------------------------------------------------------------ input (any thread)

    def receive(self, key: str, payload: bytes) -> None:
        """A sample on ``cmd/*``: keep the newest valid command per robot; drop anything else."""
        try:
            msg = self.decoder.decode(key, payload)
        except Exception:  # the decoder must not raise; a process must not die of a payload
            msg = None
            with self._lock:
                self._extra_dropped += 1
        if msg is None:
            return
        if not isinstance(msg, VelocityCommand) or msg.robot not in self.robots:
            with self._lock:
                self._extra_dropped += 1
            return
        with self._lock:
            self._pending[msg.robot] = msg

    @property
    def dropped(self) -> int:
        """Malformed or mislabelled command samples dropped so far."""
        return int(getattr(self.decoder, "dropped", 0)) + self._extra_dropped

    # ------------------------------------------------------------ the loop

    def step(self, until: float) -> int:
        """Apply the pending commands, advance the world to ``until`` [s; world clock], publish.

        Returns the number of scans published.
        """
        with self._lock:
            pending, self._pending = self._pending, {}
        for cmd in pending.values():
            self.world.apply_command(cmd)
            self.stats.commands += 1
            self.stats.commands_by_robot[cmd.robot] = self.stats.commands_by_robot.get(cmd.robot, 0) + 1
        scans = self.world.advance(until)
        for scan in scans:
            self._put(self._scan_keys[scan.robot], scan)
        self.stats.scans += len(scans)
        t = self.world.time
        if t + 1e-9 >= self._next_truth:
            truth = self.world.truth()
            dropped = self.dropped
            self.stats.dropped = dropped
            self._put(self._truth_key, _with_dropped(truth, dropped))
            self.stats.truths += 1
            self._next_truth += self.truth_period
            if self._next_truth <= t:  # far behind (a stall): resume on the grid ahead
                self._next_truth = (np.floor(t / self.truth_period + 1e-6) + 1) * self.truth_period
        if t + 1e-9 >= self._next_meta:
            self._put(self._meta_key, self.world.meta())
            self._next_meta = t + self.meta_period
        self.stats.steps += 1
        return len(scans)

    def _put(self, key: str, msg) -> None:
        try:
            self.publish(key, self.encode(msg))
        except Exception as exc:  # a transport hiccup must not stop the physics
            log.warning("world publish failed key=%s error=%s", key, exc)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> WorldStats:
        """The real-time loop: a physics step on every ``dt`` of the clock, and at each scan
        completion in between, until ``stop`` is set (or ``duration_s`` [s] of world time)."""
        start = self.clock.now()
        k = 0
        while not stop.is_set():
            now = self.clock.now() - start
            if duration_s is not None and now >= duration_s:
                break
            lag = now - k * self.dt
            if lag > self.dt:
                self.stats.late_steps += 1
                self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
                # Behind schedule (a stalled machine): catch up at once, without a burst of
                # sleeps-of-zero, and resume the fixed grid from here.
                k = int(now / self.dt)
            self.step(now)
            k += 1
            next_tick = k * self.dt
            next_scan = self.world.next_scan_time()
            self.clock.sleep_until(start + min(next_tick, max(next_scan, now)))
        return self.stats


def _with_dropped(truth: Truth, dropped: int) -> Truth:
    return msgspec.structs.replace(truth, dropped=int(dropped))


# ---------------------------------------------------------------- process shell


def serve(scenario, credentials, stop: threading.Event, endpoint: str | None = None,
          duration_s: float | None = None) -> WorldStats:
    """``phalanx world``: open the world's session from its credentials file, run until ``stop``."""
    import zenoh

    from phalanx.wire.codec import decoder_for_kind, encode
    from phalanx.wire.session import open_client, publisher_priority
    from phalanx.world.model import World

    world = World(scenario, np.random.default_rng(scenario.seed))
    robots = [r.id for r in scenario.robots]
    fleet = scenario.fleet
    with open_client(credentials, endpoint, connect_timeout_ms=10000) as session:
        publishers: dict[str, object] = {}

        def publish(key: str, payload: bytes) -> None:
            pub = publishers.get(key)
            if pub is None:
                pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, express=True,
                                                priority=publisher_priority(key))
                publishers[key] = pub
            pub.put(payload)

        server = WorldServer(
            world, fleet, robots, publish, MonotonicClock(), decoder_for_kind("cmd", fleet), encode,
            physics_rate_hz=scenario.world.physics_rate_hz, truth_rate_hz=scenario.world.truth_rate_hz,
        )
        sub = session.declare_subscriber(
            keys.cmd(fleet, "*"), lambda s: server.receive(str(s.key_expr), s.payload.to_bytes())
        )
        log.info("world started fleet=%s robots=%d physics_hz=%g sensor=%s", fleet, len(robots),
                 scenario.world.physics_rate_hz, scenario.sensor)
        try:
            stats = server.run(stop, duration_s)
        finally:
            sub.undeclare()
        log.info("world stopped steps=%d late_steps=%d max_lag_ms=%.1f scans=%d commands=%d dropped=%d",
                 stats.steps, stats.late_steps, stats.max_lag_s * 1e3, stats.scans, stats.commands, server.dropped)
        return stats
