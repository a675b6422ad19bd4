"""``phalanx agent --config FILE``: one robot's loop hosted over Zenoh on its own wall clock.

The process builds the agent from its :class:`phalanx.scenario.agent_config.AgentConfig` only, read from its
own file (:func:`phalanx.runtime.plan.read_agent_config`; it never opens the scenario, so it
cannot know the other robots), subscribes ``scan/K`` and ``op/K`` and nothing else, and stamps its samples with
its session's id (``source_info``) so an audit can tell who sent what.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import zenoh

from phalanx.agents.ports import AgentPort
from phalanx.agents.process import AgentStats
from phalanx.build import build_agent
from phalanx.clock import Clock, WallClock
from phalanx.network.model import with_network
from phalanx.runtime.session import open_client
from phalanx.runtime.transport import TransportTrace, ZenohTransport
from phalanx.scenario.agent_config import AgentConfig

log = logging.getLogger("phalanx.agent")


def serve(
    config: AgentConfig,
    credentials: Path,
    stop: threading.Event,
    endpoint: str | None = None,
    duration_s: float | None = None,
) -> AgentStats:
    """Run robot ``config.robot`` until ``stop`` is set (or ``duration_s`` [s] have passed)."""
    robot = config.robot
    clock = WallClock(config.clock_offset_s, config.clock_skew)
    with (
        open_client(credentials, endpoint, connect_timeout_ms=round(config.connect_timeout_s * 1e3)) as session,
        ZenohTransport(session, trace=TransportTrace.from_env(f"agent-{robot}")) as zenoh_t,
    ):
        # the network model carries the scenario's seed (resolved into it), as in the simulator
        transport, network = with_network(zenoh_t, config.network, clock.timebase, config.seed)
        proc = build_agent(config, transport, clock, port=open_port(config, clock, session))
        log.info(
            "agent %d started fleet=%s port=%s zid=%s neighbors=%s %s",
            robot,
            config.fleet,
            proc.port.kind,
            session.zid(),
            config.neighbors,
            proc.clock_line(),
        )
        try:
            stats = proc.run(stop, duration_s, beside=network)
        finally:
            proc.port.close()
        log.info(
            "agent %d stopped ticks=%d late_ticks=%d max_late_ms=%.1f scans=%d operator=%d dropped=%d",
            robot,
            stats.ticks,
            stats.late_ticks,
            stats.max_late_s * 1e3,
            stats.scans,
            stats.operator,
            stats.dropped,
        )
        return stats


def open_port(config: AgentConfig, clock: Clock, session: zenoh.Session) -> AgentPort | None:
    """The port ``config.port`` chooses; ``None`` for the Phalanx world (the agent's own transport)."""
    kind = config.port.kind
    if kind == "serial":
        from phalanx.runtime.serial_port import SerialPort  # pyserial is only needed on a serial robot

        return SerialPort(config.port.serial, config.robot, clock)
    if kind == "ros2":
        from phalanx.runtime.ros2_port import Ros2Port  # rosbags is only needed on a ROS 2 robot

        return Ros2Port(session, config.port.ros2, config.robot, clock)
    return None
