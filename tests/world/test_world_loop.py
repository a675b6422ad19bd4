"""The world server loop driven directly: an in-memory bus and simulated time, no Zenoh."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from phalanx import roles
from phalanx.build import build_world
from phalanx.clock import Clock, MonotonicTimebase, SimClock, SimTimebase
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Truth, VelocityCommand

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO, ["world.base='deadzone'"])  # commands take effect at once


class Tap:
    """Everything published on a bus, by key."""

    def __init__(self, bus: InMemoryBus, fleet: str):
        self.sent: list[tuple[str, bytes]] = []
        for expr in roles.RECORDER.read_exprs(fleet):
            bus.subscribe(expr, lambda k, p: self.sent.append((k, p)))

    def on(self, key):
        return [p for k, p in self.sent if k == key]


def make_server(scenario, clock):
    bus = InMemoryBus()
    tap = Tap(bus, scenario.fleet)
    server = build_world(scenario, bus, clock)
    return server, bus, tap


def test_world_server_publishes_each_scan_on_its_own_key_at_the_sweep_rate(scenario):
    server, _, tap = make_server(scenario, SimClock(SimTimebase()))
    server.run(threading.Event(), duration_s=2.0)
    dec = decoder_for_kind("scan", scenario.fleet)
    for r in scenario.robots:
        scans = [dec.decode(keys.scan(scenario.fleet, r.id), p) for p in tap.on(keys.scan(scenario.fleet, r.id))]
        assert all(s is not None and s.robot == r.id for s in scans)
        assert len(scans) == pytest.approx(2.0 / scenario.world.lidar.sweep_period_s, abs=1)
    truths = tap.on(keys.truth(scenario.fleet))
    assert len(truths) == pytest.approx(2.0 * scenario.world.truth_rate_hz, abs=1)
    assert tap.on(keys.world_meta(scenario.fleet))
    assert server.stats.late_steps == 0


def test_world_server_applies_the_newest_command_from_the_bus_and_drops_bad_ones(scenario):
    server, bus, tap = make_server(scenario, SimClock(SimTimebase()))
    key = keys.cmd(scenario.fleet, 1)
    bus.publish(key, b"garbage")
    bus.publish(key, encode(VelocityCommand(robot=2, seq=1, stamp=0.0, vx=0.5, vy=0.0)))  # mislabelled
    bus.publish(key, encode(VelocityCommand(robot=1, seq=1, stamp=0.0, vx=float("nan"), vy=0.0)))  # not finite
    bus.publish(key, encode(VelocityCommand(robot=1, seq=1, stamp=0.0, vx=0.0, vy=0.0)))
    bus.publish(key, encode(VelocityCommand(robot=1, seq=2, stamp=0.0, vx=0.3, vy=0.0)))
    assert server.next_wake() == 0.0  # a pending command wakes the world at once
    p0 = server.world.positions.copy()
    server.step(0.0)
    server.step(0.5)
    moved = np.linalg.norm(server.world.positions - p0, axis=1)
    assert moved[0] == pytest.approx(0.15, abs=0.02) and moved[1:].max() == 0.0
    assert server.dropped == 3 and server.stats.commands == 1
    truth = decoder_for_kind("truth", scenario.fleet).decode(
        keys.truth(scenario.fleet), tap.on(keys.truth(scenario.fleet))[-1]
    )
    assert isinstance(truth, Truth) and truth.dropped == 3


class StallingMonotonic:
    """A monotonic clock whose sleeps take the time asked, and one stall of half a second."""

    def __init__(self):
        self.t = 100.0
        self.sleeps = 0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.sleeps += 1
        self.t += dt
        if self.sleeps == 50:
            self.t += 0.5  # the machine froze for half a second


def test_world_server_keeps_its_rate_without_any_agent_and_catches_up_after_a_stall(scenario):
    mono = StallingMonotonic()
    clock = Clock(MonotonicTimebase(monotonic=mono, sleep=mono.sleep))
    server, _, tap = make_server(scenario, clock)
    server.run(threading.Event(), duration_s=3.0)
    assert server.world.time == pytest.approx(3.0, abs=0.06)
    assert server.stats.late_steps >= 1 and server.stats.max_lag_s >= 0.4
    stamps = [
        decoder_for_kind("truth", scenario.fleet).decode(keys.truth(scenario.fleet), p).stamp
        for p in tap.on(keys.truth(scenario.fleet))
    ]
    assert np.all(np.diff(stamps) > 0)  # after the stall truth resumes on its grid, no burst of repeats
