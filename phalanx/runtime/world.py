"""``phalanx world``: the world server loop hosted over Zenoh on wall time."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from phalanx.clock import WallClock
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario import Scenario
from phalanx.wire.session import open_client
from phalanx.world.model import World
from phalanx.world.server import WorldServer, WorldStats

log = logging.getLogger("phalanx.world")


def serve(scenario: Scenario, credentials: Path, stop: threading.Event, endpoint: str | None = None,
          duration_s: float | None = None) -> WorldStats:
    """Open the world's session from its credentials file and run until ``stop`` is set."""
    world = World(scenario, np.random.default_rng(scenario.seed))
    with open_client(credentials, endpoint, connect_timeout_ms=10000) as session, ZenohTransport(session) as transport:
        server = WorldServer(world, transport, WallClock(), physics_rate_hz=scenario.world.physics_rate_hz,
                             truth_rate_hz=scenario.world.truth_rate_hz)
        log.info("world started fleet=%s robots=%d physics_hz=%g sensor=%s", scenario.fleet, scenario.n,
                 scenario.world.physics_rate_hz, scenario.sensor)
        stats = server.run(stop, duration_s)
        log.info("world stopped steps=%d late_steps=%d max_lag_ms=%.1f scans=%d commands=%d dropped=%d",
                 stats.steps, stats.late_steps, stats.max_lag_s * 1e3, stats.scans, stats.commands, server.dropped)
        return stats
