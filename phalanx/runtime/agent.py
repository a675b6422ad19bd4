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

import numpy as np

from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.agents.process import AgentProcess, AgentStats
from phalanx.clock import WallClock
from phalanx.runtime.session import open_client
from phalanx.runtime.transport import ZenohTransport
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
    rng = np.random.default_rng(config.seed + 7919)
    schedule = TickSchedule(config.rate_hz, config.clock_jitter_s, config.tick_phase_s, rng, start_s=clock.now())
    with open_client(credentials, endpoint, connect_timeout_ms=10000) as session, ZenohTransport(session) as transport:
        proc = AgentProcess(Agent(config), transport, clock, schedule)
        log.info(
            "agent %d started fleet=%s zid=%s neighbors=%s clock_offset_s=%.3f clock_skew=%.4f rate_hz=%g",
            robot,
            config.fleet,
            session.zid(),
            config.neighbors,
            config.clock_offset_s,
            config.clock_skew,
            config.rate_hz,
        )
        stats = proc.run(stop, duration_s)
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
