"""A lost device link of an agent's port (Telemetry.links) shows in ``phalanx up``'s status
table and makes the verdict unhealthy, naming the robot and the device; a link that comes back
clears it."""

from __future__ import annotations

import numpy as np

from phalanx.runtime.status import FleetStatus, verdict
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import encode
from tests.factories import telemetry
from tests.runtime.test_status import Clock, cells, feed_truth, render, shape


def test_a_lost_lidar_shows_in_the_table_and_the_verdict():
    scn = load_scenario(None)
    st = FleetStatus(scn, clock=Clock())

    def feed(robot: int, links: dict[str, str]) -> None:
        nb = scn.robots[robot - 1].neighbors
        msg = telemetry(robot, nb, errors=np.zeros(len(nb)), tracked=[True] * len(nb), links=links)
        st.receive(keys.telemetry(scn.fleet, robot), encode(msg))

    for r in scn.robots:
        feed(r.id, {"lidar": "ok", "motor": "ok"})
    feed_truth(st, scn, shape(scn))
    assert verdict(st.snapshot()).healthy, verdict(st.snapshot()).reasons
    feed(3, {"lidar": "lost", "motor": "ok"})
    v = verdict(st.snapshot())
    assert v.reasons == ["device link lost on robot 3 (lidar)"]
    heard = cells(render(st.table("t", {"agent-3": (1, True, ""), "agent-2": (2, True, "")})), "last heard [s]")
    assert "lidar LOST" in heard["agent-3"] and "LOST" not in heard["agent-2"]
    feed(3, {"lidar": "ok", "motor": "ok"})
    assert verdict(st.snapshot()).healthy
