"""One robot's loop: the agent on its own clock, fed by a transport and its I/O port.

:class:`AgentProcess` is a loop (:mod:`phalanx.loop`) and knows nothing of Zenoh. Its scans come
from and its velocity goes to a port (:mod:`phalanx.agents.ports`: by default the Phalanx
world's ``scan/K`` and ``cmd/K``; ROS 2 or a serial RPLIDAR and motor link on a real robot). It
subscribes ``op/K`` (every command, in a small mailbox), and on each tick of its own schedule
decodes what arrived with the wire's validating decoders, hands the agent the decoded arrays
(:mod:`phalanx.agents.inputs`), runs :meth:`phalanx.agents.agent.Agent.tick`, sends the command
through the port and publishes ``telemetry/K``. A sample that fails to decode is dropped and counted in the
agent's telemetry. ``phalanx agent`` (:mod:`phalanx.runtime.agent`) hosts it over Zenoh on
wall time; ``phalanx sim`` hosts the same object on the in-memory bus and simulated time.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from phalanx import roles
from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.agents.inputs import operator_input
from phalanx.agents.ports import AgentPort, WorldPort
from phalanx.clock import Clock
from phalanx.loop import Loop, run_loops
from phalanx.wire import keys
from phalanx.wire.codec import DropStats, decoder_for_kind, encode
from phalanx.wire.messages import OperatorCommand
from phalanx.wire.transport import Mailbox, Transport

log = logging.getLogger("phalanx.agent")

OPERATOR_MAILBOX = 64
"""Operator samples kept between two ticks (the keeper republishes, so losing one is harmless)."""


@dataclass
class AgentStats:
    """Tick timing and message counts of one run, for the stop line and tests.

    A tick is *late* when it starts more than ``late_tolerance_s`` [s] after its schedule (only
    the agent knows its schedule; the health metric "ticks on time" is another measure, from
    tick periods: :func:`phalanx.analysis.health.ticks_on_time`).
    """

    ticks: int = 0
    late_ticks: int = 0
    max_late_s: float = 0.0
    scans: int = 0
    operator: int = 0
    dropped: int = 0


class AgentProcess:
    """Drives ``agent`` at the ticks of ``schedule`` on ``clock``, over ``transport``.

    ``clock``: the agent's own clock (:class:`phalanx.clock.Clock`); ``schedule``: its
    :class:`~phalanx.agents.clock.TickSchedule` on that clock, from the loop's start. The first
    tick is the schedule's first (jittered before the start, it runs at the start), so the
    ``n``-th tick takes the schedule's ``n``-th jitter draw however late the process started.
    """

    priority = 2
    reactive = False

    def __init__(
        self,
        agent: Agent,
        transport: Transport,
        clock: Clock,
        schedule: TickSchedule,
        *,
        late_tolerance_s: float = 0.02,
        port: AgentPort | None = None,
    ):
        config = agent.config
        self.agent = agent
        self.robot = config.robot
        self.transport = transport
        self.clock = clock
        self.schedule = schedule
        self.late_tolerance_s = late_tolerance_s
        self.stats = AgentStats()
        self.drops = DropStats()
        self.port: AgentPort = (
            WorldPort(transport, config.fleet, self.robot, clock, self.drops) if port is None else port
        )
        self._port_dropped = 0
        self._op_decoder = decoder_for_kind("op", config.fleet, stats=self.drops)
        self._op_suffix = keys.suffix("op", self.robot)
        self._telemetry_key = keys.telemetry(config.fleet, self.robot)
        self._operator = Mailbox(OPERATOR_MAILBOX)
        # the scan is the port's to read (the world's scan/K, or a device)
        roles.subscribe(
            roles.AGENT, transport, config.fleet, {"op": self._operator.put}, robot=self.robot, elsewhere=("scan",)
        )
        self._next, self._next_jitter = schedule.next_with_jitter()
        self._next = max(self._next, clock.now())  # jittered before the start: it runs at the start

    def _dropped(self) -> None:
        self.agent.note_dropped()
        self.stats.dropped += 1

    def take_input(self, now: float) -> None:
        """Hand the agent every operator command that arrived and the newest scan."""
        for key, payload in self._operator.drain():
            before = dict(self.drops.counts)
            msg = self._op_decoder.decode(key, payload)
            if isinstance(msg, OperatorCommand):
                self.agent.note_received(self._op_suffix)
                self.agent.on_operator(operator_input(msg), now)
                self.stats.operator += 1
            else:
                for reason, count in self.drops.counts.items():
                    if count > before.get(reason, 0):
                        self.agent.note_operator_refused(reason)
                self._dropped()
        scan = self.port.take_scan()
        while self._port_dropped < self.port.dropped:
            self._port_dropped += 1
            self._dropped()
        if scan is not None:
            self.agent.note_received(scan.source)
            self.agent.on_scan(scan.scan, scan.arrived)
            self.stats.scans += 1
        self.agent.note_links(self.port.links())

    def tick_once(self, scheduled: float, jitter_s: float = 0.0) -> None:
        """One control tick scheduled at ``scheduled`` [s; local clock], ``jitter_s`` [s] from its
        nominal time."""
        now = self.clock.now()
        late = now - scheduled
        if late > self.late_tolerance_s:
            self.stats.late_ticks += 1
        self.stats.max_late_s = max(self.stats.max_late_s, late)
        self.take_input(now)
        cmd, telemetry = self.agent.tick(now, jitter_s)
        self.port.send(cmd)
        self.transport.publish(self._telemetry_key, encode(telemetry))
        self.stats.ticks += 1

    def clock_line(self) -> str:
        """The robot's clock parameters as its start-up log states them (``key=value``): offset [s],
        skew, tick rate [Hz], phase [s], jitter [s; standard deviation], the first tick [s; own
        clock] and its jitter draw [s]. The same values in ``phalanx sim`` and ``phalanx up``."""
        return (
            f"clock_offset_s={self.clock.model.offset_s:.6f} clock_skew={self.clock.model.skew:.6f} "
            f"rate_hz={self.schedule.rate_hz:g} tick_phase_s={self.schedule.phase_s:.6f} "
            f"jitter_s={self.schedule.jitter_s:.6f} first_jitter_s={self._next_jitter:.6f}"
        )

    # ------------------------------------------------------------ the loop

    def next_wake(self) -> float:
        at = self.agent.next_command_at
        return self._next if at is None else min(self._next, at)

    def wake(self) -> None:
        at = self.agent.next_command_at
        if at is not None and at < self._next:  # a friction-compensation pulse starts or ends first
            self.port.send(self.agent.next_command(self.clock.now()))
            return
        scheduled, jitter = self._next, self._next_jitter
        self._next, self._next_jitter = self.schedule.next_with_jitter()
        self.tick_once(scheduled, jitter)

    def run(self, stop: threading.Event, duration_s: float | None = None, beside: Sequence[Loop] = ()) -> AgentStats:
        """Tick on this clock's timebase until ``stop`` is set (or ``duration_s`` [s]); the stats.

        ``beside``: loops the host runs on the same timebase (a network model's deliveries).
        """
        timebase = self.clock.timebase
        until = None if duration_s is None else timebase.now() + duration_s
        run_loops([*beside, self], timebase, stop=stop, until=until, on_error=self._log_error)
        return self.stats

    def _log_error(self, loop: Loop, exc: Exception) -> None:
        log.error("agent %d tick failed: %s", self.robot, exc, exc_info=exc)
