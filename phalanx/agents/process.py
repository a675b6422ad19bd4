"""One robot as its own OS process: the agent's loop on its own clock, over Zenoh.

:class:`AgentProcess` is the loop and knows nothing of Zenoh: it takes an
:class:`AgentTransport` (newest scan, pending operator commands, publish), the agent's own
clock and tick schedule, and a decoder. Every tick it takes the *newest* scan only (never a
backlog of stale ones), every operator command that arrived, runs
:meth:`phalanx.agents.agent.Agent.tick` and publishes ``cmd/K`` and ``telemetry/K``. A sample
that fails to decode is dropped and counted in the agent's telemetry.

:func:`serve` is the process shell (``phalanx agent --config FILE``): it builds the agent from
its own :class:`phalanx.scenario.AgentConfig` only (the launcher writes it; the process never
reads the scenario, so it cannot know the other robots), subscribes ``scan/K`` and ``op/K`` and
nothing else, and stamps its samples with its session's id
(``source_info``) so an audit can tell who sent what.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from phalanx.wire import keys
from phalanx.wire.messages import OperatorCommand, Scan, RangeBearing

log = logging.getLogger("phalanx.agent")


class AgentTransport(Protocol):
    """What the loop needs from the wire. Payloads are raw bytes, keys full key expressions."""

    def newest_scan(self) -> tuple[str, bytes] | None: ...

    def operator_samples(self) -> list[tuple[str, bytes]]: ...

    def publish(self, key: str, payload: bytes) -> None: ...


@dataclass
class AgentStats:
    """Tick timing and message counts of one run, for the stop line and tests.

    A tick is *on time* when it starts within ``late_tolerance_s`` [s; wall] of its schedule.
    """

    ticks: int = 0
    late_ticks: int = 0
    max_late_s: float = 0.0
    scans: int = 0
    operator: int = 0
    dropped: int = 0


class AgentProcess:
    """Drives ``agent`` (an :class:`phalanx.agents.agent.Agent`) at its scheduled ticks.

    ``clock``: the agent's own clock (``now()``, ``sleep_until(local, max_sleep_s)`` [s;
    local]); ``schedule``: its :class:`phalanx.agents.clock.TickSchedule`; ``decoders`` maps
    the key kinds ``"scan"`` and ``"op"`` to decoders with ``decode(key, payload) -> message |
    None`` (:func:`phalanx.wire.codec.decoder_for_kind`); ``encode(msg) -> bytes``.
    """

    def __init__(self, agent, robot: int, fleet: str, transport: AgentTransport, clock, schedule,
                 decoders: dict, encode: Callable[[object], bytes], *, late_tolerance_s: float = 0.02):
        self.agent = agent
        self.robot = robot
        self.transport = transport
        self.clock = clock
        self.schedule = schedule
        self.decoders = decoders
        self.encode = encode
        self.late_tolerance_s = late_tolerance_s
        self.stats = AgentStats()
        self._cmd_key = keys.cmd(fleet, robot)
        self._telemetry_key = keys.telemetry(fleet, robot)

    def _decode(self, key: str, payload: bytes, kind: str):
        try:
            _, key_kind, robot = keys.parse(key)
            suffix = keys.suffix(key_kind, robot)
        except ValueError:
            suffix = None
        try:
            msg = self.decoders[kind].decode(key, payload)
        except Exception:  # the decoder must not raise; a process must not die of a payload
            msg = None
        if msg is None:
            self.agent.note_dropped()
            self.stats.dropped += 1
            return None
        if suffix is not None:
            self.agent.note_received(suffix)
        return msg

    def take_input(self, now: float) -> None:
        """Hand the agent every operator command that arrived and the newest scan."""
        for key, payload in self.transport.operator_samples():
            msg = self._decode(key, payload, "op")
            if isinstance(msg, OperatorCommand):
                self.agent.on_operator(msg, now)
                self.stats.operator += 1
            elif msg is not None:
                self.agent.note_dropped()
                self.stats.dropped += 1
        sample = self.transport.newest_scan()
        if sample is not None:
            msg = self._decode(*sample, "scan")
            if isinstance(msg, (Scan, RangeBearing)):
                self.agent.on_scan(msg, now)
                self.stats.scans += 1
            elif msg is not None:
                self.agent.note_dropped()
                self.stats.dropped += 1

    def tick_once(self, scheduled: float) -> None:
        """One control tick scheduled at ``scheduled`` [s; local clock]."""
        now = self.clock.now()
        late = now - scheduled
        if late > self.late_tolerance_s:
            self.stats.late_ticks += 1
        self.stats.max_late_s = max(self.stats.max_late_s, late)
        self.take_input(now)
        cmd, telemetry = self.agent.tick(now)
        self.transport.publish(self._cmd_key, self.encode(cmd))
        self.transport.publish(self._telemetry_key, self.encode(telemetry))
        self.stats.ticks += 1

    def run(self, stop: threading.Event, max_ticks: int | None = None) -> AgentStats:
        """Tick until ``stop`` is set (or ``max_ticks`` ticks); returns the stats."""
        while not stop.is_set():
            t = self.schedule.next()
            while not stop.is_set() and not self.clock.sleep_until(t, 0.25):
                pass
            if stop.is_set():
                break
            try:
                self.tick_once(t)
            except Exception:  # the loop goes on; the failure is logged, never per tick twice
                log.exception("agent %d tick failed", self.robot)
            if max_ticks is not None and self.stats.ticks >= max_ticks:
                break
        return self.stats


class ZenohAgentTransport:
    """The agent's two subscriptions and two publishers on one Zenoh session.

    ``scan/K`` through a one-slot ring (newest only); ``op/K`` through a small ring (drained
    every tick; the operator republishes the command in force, so losing one is harmless).
    Puts carry ``source_info`` with this session's id.
    """

    def __init__(self, session, fleet: str, robot: int):
        import zenoh

        from phalanx.wire.session import newest_only_subscriber

        self._zenoh = zenoh
        self._scan = newest_only_subscriber(session, keys.scan(fleet, robot))
        self._op = session.declare_subscriber(keys.op(fleet, robot), zenoh.handlers.RingChannel(8))
        self._publishers = {
            keys.cmd(fleet, robot): session.declare_publisher(
                keys.cmd(fleet, robot), congestion_control=zenoh.CongestionControl.DROP, express=True),
            keys.telemetry(fleet, robot): session.declare_publisher(
                keys.telemetry(fleet, robot), congestion_control=zenoh.CongestionControl.DROP),
        }
        self._sn = 0

    def newest_scan(self) -> tuple[str, bytes] | None:
        s = self._scan.try_recv()
        return None if s is None else (str(s.key_expr), s.payload.to_bytes())

    def operator_samples(self) -> list[tuple[str, bytes]]:
        out = []
        for _ in range(64):
            s = self._op.try_recv()
            if s is None:
                break
            out.append((str(s.key_expr), s.payload.to_bytes()))
        return out

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers[key]
        self._sn += 1
        pub.put(payload, source_info=self._zenoh.SourceInfo(pub.id, self._sn))

    def close(self) -> None:
        for pub in self._publishers.values():
            pub.undeclare()
        self._scan.undeclare()
        self._op.undeclare()


def serve(config, credentials, stop: threading.Event, endpoint: str | None = None) -> AgentStats:
    """``phalanx agent``: the process of robot ``config.robot`` (an
    :class:`phalanx.scenario.AgentConfig`), until ``stop`` is set."""
    from phalanx.agents.agent import Agent
    from phalanx.agents.clock import TickSchedule, WallClock
    from phalanx.wire.codec import DropStats, decoder_for_kind, encode
    from phalanx.wire.session import open_client

    robot = config.robot
    agent = Agent(config)
    clock = WallClock(config.clock_offset_s, config.clock_skew)
    rng = np.random.default_rng(config.seed + 7919)
    schedule = TickSchedule(config.rate_hz, config.clock_jitter_s, config.tick_phase_s, rng, start_s=clock.now())
    with open_client(credentials, endpoint, connect_timeout_ms=10000) as session:
        transport = ZenohAgentTransport(session, config.fleet, robot)
        log.info("agent %d started fleet=%s zid=%s neighbors=%s clock_offset_s=%.3f clock_skew=%.4f rate_hz=%g",
                 robot, config.fleet, session.zid(), config.neighbors, config.clock_offset_s,
                 config.clock_skew, config.rate_hz)
        drops = DropStats()
        decoders = {"scan": decoder_for_kind("scan", config.fleet, stats=drops),
                    "op": decoder_for_kind("op", config.fleet, stats=drops)}
        proc = AgentProcess(agent, robot, config.fleet, transport, clock, schedule, decoders, encode)
        try:
            stats = proc.run(stop)
        finally:
            transport.close()
        log.info("agent %d stopped ticks=%d late_ticks=%d max_late_ms=%.1f scans=%d operator=%d dropped=%d",
                 robot, stats.ticks, stats.late_ticks, stats.max_late_s * 1e3, stats.scans, stats.operator, stats.dropped)
        return stats
