"""The process classes driven directly: in-memory bus, simulated clocks, no Zenoh."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from phalanx.agents.clock import SimClock, ClockModel, TickSchedule
from phalanx.agents.process import AgentProcess
from phalanx.operator.cli import CommandKeeper, OperatorLink, motion_from_commands, play_script
from phalanx.operator.commands import OperatorModel, ShapeMotion
from phalanx.operator.teleop import QUIT, Teleop, parse_keys
from phalanx.scenario import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Truth, VelocityCommand
from phalanx.world.model import World
from phalanx.world.server import WorldServer

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


class FakeClock:
    """Simulated monotonic time; ``sleep_until`` jumps."""

    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.t = max(self.t, t)


class Bus:
    def __init__(self):
        self.sent: list[tuple[str, bytes]] = []

    def __call__(self, key, payload):
        self.sent.append((key, payload))

    def on(self, key):
        return [p for k, p in self.sent if k == key]


def make_server(scenario, duration=None):
    bus, clock = Bus(), FakeClock()
    world = World(scenario, np.random.default_rng(1))
    server = WorldServer(world, scenario.fleet, [r.id for r in scenario.robots], bus, clock,
                         decoder_for_kind("cmd", scenario.fleet), encode,
                         physics_rate_hz=scenario.world.physics_rate_hz, truth_rate_hz=scenario.world.truth_rate_hz)
    return server, bus, clock


def test_world_server_publishes_each_scan_on_its_own_key_at_the_sweep_rate(scenario):
    server, bus, clock = make_server(scenario)
    stop = threading.Event()
    server.run(stop, duration_s=2.0)
    dec = decoder_for_kind("scan", scenario.fleet)
    for r in scenario.robots:
        scans = [dec.decode(keys.scan(scenario.fleet, r.id), p) for p in bus.on(keys.scan(scenario.fleet, r.id))]
        assert all(s is not None and s.robot == r.id for s in scans)
        assert len(scans) == pytest.approx(2.0 / scenario.world.lidar.sweep_period_s, abs=1)
    truths = bus.on(keys.truth(scenario.fleet))
    assert len(truths) == pytest.approx(2.0 * scenario.world.truth_rate_hz, abs=1)
    assert bus.on(keys.world_meta(scenario.fleet))
    assert server.stats.late_steps == 0


def test_world_server_applies_the_newest_command_and_drops_bad_ones(scenario):
    server, bus, clock = make_server(scenario)
    key = keys.cmd(scenario.fleet, 1)
    server.receive(key, b"garbage")
    server.receive(key, encode(VelocityCommand(robot=2, seq=1, stamp=0.0, vx=0.5, vy=0.0)))  # mislabelled
    server.receive(key, encode(VelocityCommand(robot=1, seq=1, stamp=0.0, vx=0.0, vy=0.0)))
    server.receive(key, encode(VelocityCommand(robot=1, seq=2, stamp=0.0, vx=0.3, vy=0.0)))
    p0 = server.world.positions.copy()
    server.step(0.5)
    moved = np.linalg.norm(server.world.positions - p0, axis=1)
    assert moved[0] == pytest.approx(0.15, abs=0.02) and moved[1:].max() == 0.0
    assert server.dropped == 2 and server.stats.commands == 1
    truth = decoder_for_kind("truth", scenario.fleet).decode(keys.truth(scenario.fleet), bus.on(keys.truth(scenario.fleet))[-1])
    assert isinstance(truth, Truth) and truth.dropped == 2


def test_world_server_keeps_its_rate_without_any_agent_and_catches_up_after_a_stall(scenario):
    server, bus, clock = make_server(scenario)
    stop = threading.Event()
    real_step = server.step
    calls = {"n": 0}

    def stalling_step(until):
        calls["n"] += 1
        if calls["n"] == 50:
            clock.t += 0.5  # the machine froze for half a second
        return real_step(until)

    server.step = stalling_step
    server.run(stop, duration_s=3.0)
    assert server.world.time == pytest.approx(3.0, abs=0.02)
    assert server.stats.late_steps >= 1


class FakeAgent:
    def __init__(self):
        self.scans, self.ops, self.received, self.dropped, self.ticks = [], [], {}, 0, []

    def on_scan(self, msg, now):
        self.scans.append((msg.seq, now))

    def on_operator(self, msg, now):
        self.ops.append(msg.seq)

    def note_received(self, suffix):
        self.received[suffix] = self.received.get(suffix, 0) + 1

    def note_dropped(self):
        self.dropped += 1

    def tick(self, now):
        self.ticks.append(now)
        cmd = VelocityCommand(robot=1, seq=len(self.ticks), stamp=now, vx=0.0, vy=0.0)
        return cmd, cmd


class FakeTransport:
    def __init__(self):
        self.scan = None
        self.ops = []
        self.out = []

    def newest_scan(self):
        s, self.scan = self.scan, None
        return s

    def operator_samples(self):
        o, self.ops = self.ops, []
        return o

    def publish(self, key, payload):
        self.out.append(key)


def test_agent_process_ticks_on_its_own_clock_takes_the_newest_scan_and_counts_drops(scenario):
    from phalanx.wire.messages import Scan, pack_f32

    fleet = scenario.fleet
    agent, tr = FakeAgent(), FakeTransport()
    model = ClockModel(36000.0, 0.03)
    clock = SimClock(model)
    schedule = TickSchedule(5.0, 0.0, 0.05, start_s=clock.now())
    decoders = {"scan": decoder_for_kind("scan", fleet), "op": decoder_for_kind("op", fleet)}
    proc = AgentProcess(agent, 1, fleet, tr, _Sleeper(clock), schedule, decoders, lambda m: b"x")
    scan = Scan(robot=1, seq=7, stamp=0.0, angle_min=0.0, angle_increment=0.1, sweep_period=0.2,
                ranges=pack_f32(np.ones(360)))
    tr.scan = (keys.scan(fleet, 1), encode(scan))
    op = OperatorModel(scenario).command(1, ShapeMotion(), 5)
    tr.ops = [(keys.op(fleet, 1), encode(op)), (keys.op(fleet, 1), b"\xc1junk")]
    proc.run(threading.Event(), max_ticks=10)
    assert len(agent.ticks) == 10
    assert np.diff(agent.ticks) == pytest.approx(0.2)  # 5 Hz on the agent's own clock
    assert agent.ticks[0] > 36000.0
    assert agent.scans == [(7, agent.ticks[0])] and agent.ops == [5]
    assert agent.dropped == 1 and agent.received == {"scan/1": 1, "op/1": 1}
    assert tr.out.count(keys.cmd(fleet, 1)) == 10 and tr.out.count(keys.telemetry(fleet, 1)) == 10


class _Sleeper:
    """A SimClock with the WallClock signature ``sleep_until(local, max_sleep_s)``."""

    def __init__(self, clock):
        self.clock = clock

    def now(self):
        return self.clock.now()

    def sleep_until(self, t, max_sleep_s=1.0):
        return self.clock.sleep_until(t)


def test_the_shape_motion_is_recovered_from_the_sigmas(scenario):
    model = OperatorModel(scenario)
    m = ShapeMotion(vx=0.1, vy=-0.05, omega=math.radians(7.0)).scaling(1.0, 1.5, 4.0)
    cmds = {c.robot: c for c in model.commands(m, 3)}
    back = motion_from_commands(scenario, cmds)
    assert (back.vx, back.vy) == pytest.approx((0.1, -0.05), abs=1e-5)
    assert back.omega == pytest.approx(math.radians(7.0), abs=1e-5)
    assert (back.scale_target, back.scale_rate) == pytest.approx((1.5, 0.125))
    assert motion_from_commands(scenario, {}) is None


def test_keeper_keeps_the_newest_per_robot_and_republishes_the_scale_reached(scenario):
    bus = Bus()
    fleet = scenario.fleet
    keeper = CommandKeeper(fleet, [1, 2, 3, 4], decoder_for_kind("op", fleet), encode, bus)
    model = OperatorModel(scenario)
    ramp = ShapeMotion().scaling(1.0, 2.0, 10.0)
    for c in model.commands(ramp, 100):
        keeper.receive(keys.op(fleet, c.robot), encode(c), now=0.0)
    for c in model.commands(ShapeMotion(), 50):  # older seq: ignored
        keeper.receive(keys.op(fleet, c.robot), encode(c), now=1.0)
    keeper.receive(keys.op(fleet, 1), b"junk")
    assert keeper.dropped == 1
    assert keeper.republish(5.0) == 4
    dec = decoder_for_kind("op", fleet)
    out = [dec.decode(k, p) for k, p in bus.sent]
    assert {o.seq for o in out} == {100}
    assert all(o.scale == pytest.approx(1.5) for o in out)  # 5 s into a 1 -> 2 ramp over 10 s


def test_operator_link_composes_commands_with_growing_seq(scenario):
    bus = Bus()
    keeper = CommandKeeper(scenario.fleet, [1, 2, 3, 4], decoder_for_kind("op", scenario.fleet), encode, bus)
    link = OperatorLink(scenario, keeper, bus, encode)
    s1 = link.send(ShapeMotion().translated(0.1, 0.0))
    s2 = link.send(link.current().rotated(math.radians(10)))
    assert s2 > s1
    now = link.current()
    assert (now.vx, now.omega) == pytest.approx((0.1, math.radians(10)), abs=1e-5)
    assert len(bus.sent) == 8


def test_play_script_sends_each_change_at_its_time(scenario):
    from phalanx.scenario import RotateStep, StopStep, TranslateStep

    bus = Bus()
    keeper = CommandKeeper(scenario.fleet, [1, 2, 3, 4], decoder_for_kind("op", scenario.fleet), encode, bus)
    link = OperatorLink(scenario, keeper, bus, encode)
    t = {"now": 0.0}

    class Ev(threading.Event):
        def wait(self, timeout=None):
            t["now"] += timeout or 0.0
            return False

    steps = [TranslateStep(at_s=0.0, vx_m_s=0.1, vy_m_s=0.0), RotateStep(at_s=1.0, omega_deg_s=5.0), StopStep(at_s=2.0)]
    n = play_script(link, steps, Ev(), clock=lambda: t["now"])
    assert n == 3 and t["now"] == pytest.approx(2.0, abs=0.11)
    assert link.current().label == "stop"


def test_teleop_maps_keys_to_motions():
    tele = Teleop()
    names = list(parse_keys([b"w", b"\x1b[", b"C", b"dq+ ", b"x", b"w"]))
    assert names == ["up", "right", "right", "q", "+", "space", "x", "up"]
    sent = []
    assert tele.feed(names, sent.append) == 6
    assert len(sent) == 6  # stops at x
    assert (sent[2].vx, sent[2].vy) == pytest.approx((0.04, 0.02))
    assert sent[3].omega == pytest.approx(math.radians(2.0))
    assert sent[4].scale_target == pytest.approx(1.1)
    assert (sent[5].vx, sent[5].vy, sent[5].omega) == (0.0, 0.0, 0.0)
    assert tele.key("x") == QUIT and tele.key("z") is None


def test_fleet_overrides_pick_the_lattice_beyond_four():
    from phalanx.runtime.launcher import fleet_overrides

    assert fleet_overrides(SCENARIO, [], 4) == []
    assert fleet_overrides(SCENARIO, [], 9) == ['formation.shape="lattice"', "formation.robots=9"]
    from phalanx.errors import InputError

    with pytest.raises(InputError, match="at least 3"):
        fleet_overrides(SCENARIO, [], 2)


def test_runtime_commands_turn_input_errors_into_status_2(tmp_path):
    import typer
    from typer.testing import CliRunner

    from phalanx.runtime.commands import register

    app = typer.Typer()
    register(app)
    runner = CliRunner()
    res = runner.invoke(app, ["agent", "--config", str(tmp_path / "nope.json"), "--credentials", str(tmp_path / "c.json")])
    assert res.exit_code == 2 and "no such file" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["up", "--agents", "2", "--duration", "1"])
    assert res.exit_code == 2 and "at least 3 robots" in res.output
    res = runner.invoke(app, ["operator", "--credentials", str(tmp_path / "c.json"), "translate", "0.1", "0"])
    assert res.exit_code == 2 and "credentials" in res.output
    res = runner.invoke(app, ["router", "--run-dir", str(tmp_path / "rd"), "--print-config"])
    assert res.exit_code == 0 and '"access_control"' in res.output
