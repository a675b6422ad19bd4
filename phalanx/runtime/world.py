"""``phalanx world``: the world server loop hosted over Zenoh on wall time."""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path

import numpy as np

from phalanx.clock import WallClock
from phalanx.errors import InputError
from phalanx.runtime.session import open_client
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario.schema import Scenario
from phalanx.wire.transport import Transport
from phalanx.world.model import World
from phalanx.world.server import WorldServer, WorldStats

log = logging.getLogger("phalanx.world")


def serve(
    scenario: Scenario,
    credentials: Path,
    stop: threading.Event,
    endpoint: str | None = None,
    duration_s: float | None = None,
    snapshot: Path | None = None,
    resume: Path | None = None,
) -> WorldStats:
    """Open the world's session from its credentials file and run until ``stop`` is set.

    ``snapshot``: write the world's state there every second; ``resume``: start from such a file
    (world time and positions) instead of the scenario's start.
    """
    if resume is None:
        world = World(scenario, np.random.default_rng(scenario.seed))
    else:
        snap = load_snapshot(resume)
        # the noise is not replayed: a resumed world draws from a generator of its own
        world = World(scenario, np.random.default_rng([scenario.seed, int(float(snap.get("time", 0)) * 1000)]))
        try:
            world.restore(snap)
        except (KeyError, ValueError) as exc:
            raise InputError(f"--resume {resume}: {exc}; pass a snapshot this fleet's world wrote") from None
        log.info("world resumed from=%s time_s=%.3f", resume, world.time)
    with open_client(credentials, endpoint, connect_timeout_ms=10000) as session, ZenohTransport(session) as transport:
        robots_io: Transport = transport
        stand_in = None
        if scenario.port.kind == "ros2":
            from phalanx.runtime.ros2_robots import Ros2Robots  # rosbags: only when robots are on ROS 2

            stand_in = robots_io = Ros2Robots(transport, session, scenario)
            log.info("world serves robots as ROS 2 nodes domain_id=%d", scenario.port.ros2.domain_id)
        server = WorldServer(
            world,
            robots_io,
            WallClock(),
            physics_rate_hz=scenario.world.physics_rate_hz,
            truth_rate_hz=scenario.world.truth_rate_hz,
            snapshot_path=snapshot,
        )
        log.info(
            "world started fleet=%s robots=%d physics_hz=%g sensor=%s",
            scenario.fleet,
            scenario.n,
            scenario.world.physics_rate_hz,
            scenario.sensor,
        )
        try:
            stats = server.run(stop, duration_s)
        finally:
            if stand_in is not None:
                stand_in.close()
        log.info(
            "world stopped steps=%d late_steps=%d max_lag_ms=%.1f scans=%d commands=%d dropped=%d truths=%d",
            stats.steps,
            stats.late_steps,
            stats.max_lag_s * 1e3,
            stats.scans,
            stats.commands,
            server.dropped,
            stats.truths,
        )
        return stats


def load_snapshot(path: Path) -> dict:
    """A world snapshot file (:meth:`World.snapshot` as JSON), or a clear :class:`InputError`."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(
            f"--resume {path}: cannot read a world snapshot ({exc}); pass the file `phalanx world --snapshot` wrote"
        ) from None
    if not isinstance(data, dict):
        raise InputError(f"--resume {path}: not a world snapshot (a JSON object with time and positions)")
    return data
