"""A world that restarts resumes from its snapshot: world time and positions, not the scenario's start."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from phalanx.build import build_world, world_model
from phalanx.clock import SimClock, SimTimebase
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import VelocityCommand, unpack_f32
from phalanx.world.model import World

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO, ["world.base='deadzone'"])  # commands take effect at once


def moved_world(scenario) -> World:
    """A world 3.3 s in, every robot having driven at 0.1 m/s along its body x for 0.3 s."""
    w = World(scenario, np.random.default_rng(1))
    w.advance(3.0)
    for r in scenario.robots:
        w.apply_command(VelocityCommand(robot=r.id, seq=1, stamp=0.0, vx=0.1, vy=0.0))
    w.advance(3.3)
    return w


def test_restore_puts_the_robots_where_the_snapshot_has_them_at_its_time(scenario):
    w = moved_world(scenario)
    start = np.array([r.position_m for r in scenario.robots])
    snap = json.loads(json.dumps(w.snapshot()))  # as written to the file
    assert snap["time"] == pytest.approx(3.3)
    # the robots did move: 0.29 s of 0.1 m/s (latched at the first tick after 3.0 s)
    assert np.linalg.norm(np.array(snap["positions"]) - start, axis=1) == pytest.approx(0.029, abs=1e-3)
    fresh = World(scenario, np.random.default_rng(2))
    fresh.restore(snap)
    assert fresh.time == pytest.approx(3.3)
    np.testing.assert_allclose(fresh.positions, w.positions, atol=1e-12)
    np.testing.assert_allclose(fresh.velocities, 0.0)  # at rest: a stale command would have timed out
    scans = fresh.advance(4.0)
    assert scans and all(3.3 < s.stamp <= 4.0 for s in scans)
    for r in scenario.robots:
        mine = [s for s in scans if s.robot == r.id]
        assert mine[0].seq == snap["seq"][r.id - 1] + 1  # sequence numbers go on
    np.testing.assert_allclose(fresh.positions, w.positions, atol=1e-12)  # nobody commanded: still there


def test_restore_refuses_a_snapshot_of_another_fleet_or_size(scenario):
    snap = moved_world(scenario).snapshot()
    w = World(scenario, np.random.default_rng(2))
    with pytest.raises(ValueError, match="fleet"):
        w.restore(dict(snap, fleet="other"))
    with pytest.raises(ValueError, match="positions"):
        w.restore(dict(snap, positions=snap["positions"][:2]))
    with pytest.raises(ValueError, match="positions"):
        w.restore(dict(snap, time=float("nan")))


def test_world_server_writes_a_snapshot_every_second_that_a_new_server_resumes_from(scenario, tmp_path):
    path = tmp_path / "world.snapshot.json"
    bus = InMemoryBus()
    clock = SimClock(SimTimebase())
    server = build_world(scenario, bus, clock, snapshot_path=path)
    server.run(threading.Event(), duration_s=2.5)
    snap = json.loads(path.read_text())
    assert 1.9 <= snap["time"] <= 2.5
    # a second world resumes from the file: its first truth is at the snapshot's time and positions
    w2 = world_model(scenario, resume=snap)
    truths = []
    bus2 = InMemoryBus()
    bus2.subscribe(keys.truth(scenario.fleet), lambda k, p: truths.append(p))
    server2 = build_world(scenario, bus2, SimClock(SimTimebase()), world=w2)
    server2.run(threading.Event(), duration_s=0.5)
    dec = decoder_for_kind("truth", scenario.fleet)
    first = dec.decode(keys.truth(scenario.fleet), truths[0])
    assert first.stamp == pytest.approx(snap["time"])
    np.testing.assert_allclose(unpack_f32(first.positions).reshape(-1, 2), snap["positions"], atol=1e-6)
