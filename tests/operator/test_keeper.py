"""The operator's loops driven directly: the keeper, the link, the script player, teleop."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from phalanx.build import build_keeper
from phalanx.clock import SimClock, SimTimebase
from phalanx.loop import run_loops
from phalanx.operator.commands import OperatorModel, ShapeMotion
from phalanx.operator.keeper import ScriptPlayer
from phalanx.operator.teleop import QUIT, Teleop, parse_keys
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import RotateStep, StopStep, TranslateStep
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import SEQ_MODULUS, seq_newer

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


class Tap:
    def __init__(self, bus, fleet):
        self.sent = []
        self.decoder = decoder_for_kind("op", fleet)
        bus.subscribe(keys.op(fleet, "*"), lambda k, p: self.sent.append(self.decoder.decode(k, p)))


def test_the_shape_motion_is_recovered_from_the_sigmas(scenario):
    model = OperatorModel(scenario)
    m = ShapeMotion(vx=0.1, vy=-0.05, omega=math.radians(7.0)).scaling(1.0, 1.5, 4.0)
    back = model.motion({c.robot: c for c in model.commands(m, 3)})
    assert (back.vx, back.vy) == pytest.approx((0.1, -0.05), abs=1e-5)
    assert back.omega == pytest.approx(math.radians(7.0), abs=1e-5)
    assert (back.scale_target, back.scale_rate) == pytest.approx((1.5, 0.125))
    assert model.motion({}) is None


def test_keeper_keeps_the_newest_per_robot_and_republishes_the_scale_reached(scenario):
    timebase = SimTimebase()
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=0.5)
    model = OperatorModel(scenario)
    for c in model.commands(ShapeMotion().scaling(1.0, 1.25, 10.0), 100):  # 0.025/s: the limit
        bus.publish(keys.op(scenario.fleet, c.robot), encode(c))
    timebase.t = 1.0
    for c in model.commands(ShapeMotion(), 50):  # older seq: ignored
        bus.publish(keys.op(scenario.fleet, c.robot), encode(c))
    bus.publish(keys.op(scenario.fleet, 1), b"junk")
    assert keeper.dropped == 1
    tap = Tap(bus, scenario.fleet)
    timebase.t = 5.0
    assert keeper.republish(timebase.now()) == 4
    assert {o.seq for o in tap.sent} == {100}
    assert all(o.scale == pytest.approx(1.125) for o in tap.sent)  # 5 s into a 1 -> 1.25 ramp over 10 s


def test_the_keeper_holds_and_shows_what_the_robots_execute_not_what_was_asked(scenario):
    """A raw command beyond the limits (2 m/s, scale 1 -> 3 at once) is held as the robots clamp
    it: the speed cut to max_speed_m_s, the scale ramping from where it was toward max_scale at
    max_scale_rate; that is what it republishes and what "in force" says."""
    timebase = SimTimebase()
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=0.5)
    lim = keeper.model.limits
    model = OperatorModel(scenario)
    for seq, motion in ((7, ShapeMotion()), (8, ShapeMotion(vx=2.0, scale=3.0, scale_target=3.0))):
        for c in model.commands(motion, seq):
            bus.publish(keys.op(scenario.fleet, c.robot), encode(c))
    timebase.t = 4.0
    m = keeper.current()
    assert (m.vx, m.vy) == pytest.approx((lim.max_speed_m_s, 0.0), abs=1e-6)
    assert m.scale == pytest.approx(1.0 + 4.0 * lim.max_scale_rate)
    assert m.scale_target == lim.max_scale and m.scale_rate == pytest.approx(lim.max_scale_rate)
    tap = Tap(bus, scenario.fleet)
    keeper.republish(timebase.now())
    assert {(o.scale_target, o.scale_rate) for o in tap.sent} == {(lim.max_scale, lim.max_scale_rate)}


def test_a_keeper_that_hears_nothing_puts_a_stop_in_force_then_republishes_every_period(scenario):
    timebase = SimTimebase()
    bus = InMemoryBus()
    tap = Tap(bus, scenario.fleet)
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=0.5, listen_s=1.0, seq_clock=lambda: 0)
    run_loops([keeper], timebase, until=3.0)
    first = tap.sent[:4]
    assert {o.label for o in first} == {"stop"} and {o.seq for o in first} == {0}
    assert len(tap.sent) == 4 * (1 + 4)  # the stop at 1.0 s, then republished at 1.5, 2, 2.5 and 3 s
    assert keeper.current().label == "stop"


def test_operator_link_composes_commands_with_growing_seq(scenario):
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(SimTimebase()), period_s=None)
    tap = Tap(bus, scenario.fleet)
    s1 = keeper.link.send(ShapeMotion().translated(0.1, 0.0))
    s2 = keeper.link.send(keeper.link.current().rotated(math.radians(10)))
    assert s2 > s1
    now = keeper.link.current()
    assert (now.vx, now.omega) == pytest.approx((0.1, math.radians(10)), abs=1e-5)
    assert len(tap.sent) == 8


def test_the_script_player_sends_each_change_at_its_time(scenario):
    timebase = SimTimebase()
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=None)
    sent_at = []
    bus.subscribe(keys.op(scenario.fleet, 1), lambda k, p: sent_at.append(timebase.now()))
    steps = [TranslateStep(at_s=0.0, vx_m_s=0.1, vy_m_s=0.0), RotateStep(at_s=1.0, omega_deg_s=5.0), StopStep(at_s=2.0)]
    player = ScriptPlayer(keeper.link, steps, SimClock(timebase), start_after_s=0.5)
    run_loops([player], timebase)  # ends by itself when the script is done
    assert player.sent == 3 and sent_at == pytest.approx([0.5, 1.5, 2.5])
    assert keeper.link.current().label == "stop"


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


def test_the_keeper_holds_nothing_a_robot_refuses_so_its_republish_never_launders_one(scenario):
    """A raw command with a negative scale (or the wrong neighbours) is refused by every robot; the
    keeper drops it too: held and republished with its scale clamped into range, it would become
    a command the robots take."""
    timebase = SimTimebase()
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=0.5)
    model = OperatorModel(scenario)
    good = model.command(1, ShapeMotion(), 7)
    bus.publish(keys.op(scenario.fleet, 1), encode(good))
    for bad in (
        msgspec.structs.replace(good, seq=8, scale=-5e16),
        msgspec.structs.replace(good, seq=9, scale_target=0.0),
        msgspec.structs.replace(good, seq=10, neighbors=[9, 8]),
        msgspec.structs.replace(good, seq=11, sigma_translation=good.sigma_translation[:4]),
    ):
        bus.publish(keys.op(scenario.fleet, 1), encode(bad))
    assert keeper.dropped == 4 and keeper.in_force()[1].seq == 7


def test_seqs_planted_half_the_range_apart_lock_no_robot_the_next_command_reaches_every_one(scenario):
    """Robot 1 holds a seq planted 2**52 - 1 ahead, robot 2 one a little past that, robots 3 and 4
    the operator's: no single seq is newer than all of them, so the robots whose seq the common
    one is not newer than get their own successor; every robot's next command is newer than the
    one it holds."""
    timebase = SimTimebase()
    bus = InMemoryBus()
    keeper = build_keeper(scenario, bus, SimClock(timebase), period_s=0.5, seq_clock=lambda: 1000)
    model = OperatorModel(scenario)
    c = 1000
    planted = {1: c + SEQ_MODULUS // 2 - 1, 2: c + SEQ_MODULUS // 2 + 500, 3: c, 4: c}
    for robot, seq in planted.items():
        bus.publish(keys.op(scenario.fleet, robot), encode(model.command(robot, ShapeMotion(), seq)))
    tap = Tap(bus, scenario.fleet)
    keeper.link.send(ShapeMotion())
    sent = {o.robot: o.seq for o in tap.sent}
    assert sorted(sent) == [1, 2, 3, 4]
    assert all(seq_newer(sent[r], planted[r]) for r in planted), (sent, planted)
