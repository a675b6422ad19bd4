"""``phalanx world``: the world loop (:func:`phalanx.build.build_world`) hosted over Zenoh on wall time."""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path

from phalanx.build import build_world, world_model
from phalanx.clock import WallClock
from phalanx.errors import InputError
from phalanx.network.model import with_network
from phalanx.runtime.session import connect_timeout_ms, open_client
from phalanx.runtime.transport import TransportTrace, ZenohTransport
from phalanx.scenario.schema import Scenario
from phalanx.wire.transport import Transport
from phalanx.world.loop import WorldStats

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
    try:
        world = world_model(scenario, resume=None if resume is None else load_snapshot(resume))
    except (KeyError, ValueError) as exc:
        raise InputError(f"--resume {resume}: {exc}; pass a snapshot this fleet's world wrote") from None
    if resume is not None:
        log.info("world resumed from=%s time_s=%.3f", resume, world.time)
    with (
        open_client(credentials, endpoint, connect_timeout_ms=connect_timeout_ms(scenario.n)) as session,
        ZenohTransport(session, trace=TransportTrace.from_env("world")) as zenoh_t,
    ):
        clock = WallClock()
        transport, network = with_network(zenoh_t, scenario.network, clock.timebase, scenario.seed)
        robots_io: Transport = transport
        stand_in = None
        if scenario.port.kind == "ros2":
            from phalanx.runtime.ros2_robots import Ros2Robots  # rosbags: only when robots are on ROS 2

            # its ROS 2 topics go straight over the session: the network model is Phalanx's keys'
            stand_in = robots_io = Ros2Robots(transport, session, scenario)
            log.info("world serves robots as ROS 2 nodes domain_id=%d", scenario.port.ros2.domain_id)
        server = build_world(scenario, robots_io, clock, world=world, snapshot_path=snapshot)
        log.info(
            "world started fleet=%s robots=%d physics_hz=%g sensor=%s",
            scenario.fleet,
            scenario.n,
            scenario.world.physics_rate_hz,
            scenario.sensor,
        )
        try:
            stats = server.run(stop, duration_s, beside=network)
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
