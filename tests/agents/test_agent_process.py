"""The agent's loop driven directly: its own skewed clock on simulated time, an in-memory bus."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from phalanx.agents.actuation import Drive
from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.agents.inputs import LidarSweep, OperatorInput
from phalanx.agents.process import AgentProcess
from phalanx.clock import SimClock, SimTimebase
from phalanx.loop import run_loops
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import OperatorCommand, Scan, Telemetry, VelocityCommand, pack_f32
from tests.agents import synthetic as S


class RecordingAgent(Agent):
    """The real agent, remembering what it was handed."""

    def __init__(self, config):
        super().__init__(config)
        self.scans, self.ops, self.ticks = [], [], []

    def on_scan(self, msg, now):
        self.scans.append((msg, now))
        super().on_scan(msg, now)

    def on_operator(self, msg, now):
        self.ops.append(msg)
        super().on_operator(msg, now)

    def tick(self, now, jitter_s=0.0):
        self.ticks.append(now)
        return super().tick(now, jitter_s)


def scan_payload(seq, **kw):
    return encode(
        Scan(
            robot=1,
            seq=seq,
            stamp=0.0,
            angle_min=0.0,
            angle_increment=0.1,
            sweep_period=0.2,
            ranges=pack_f32(np.ones(360)),
            **kw,
        )
    )


def test_agent_process_ticks_on_its_own_clock_takes_the_newest_scan_and_counts_drops():
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(1.0, 1.0), estimates=(True, False))
    fleet = cfg.fleet
    timebase = SimTimebase()
    clock = SimClock(timebase, offset_s=36000.0, skew=0.03)
    bus = InMemoryBus()
    out = []
    bus.subscribe(keys.cmd(fleet, 1), lambda k, p: out.append(k))
    bus.subscribe(keys.telemetry(fleet, 1), lambda k, p: out.append(k))
    agent = RecordingAgent(cfg)
    proc = AgentProcess(agent, bus, clock, TickSchedule(5.0, 0.0, 0.17, start_s=clock.now()))
    timebase.t = 0.1
    bus.publish(keys.scan(fleet, 1), scan_payload(6))
    timebase.t = 0.15
    bus.publish(keys.scan(fleet, 1), scan_payload(7))  # newer: the only one the tick takes
    arrived = clock.now()
    zero = pack_f32([0.0, 0.0])
    op = OperatorCommand(
        robot=1, seq=5, neighbors=[2, 3], sigma_translation=zero, sigma_rotation=zero, sigma_scaling=zero
    )
    bus.publish(keys.op(fleet, 1), encode(op))
    bus.publish(keys.op(fleet, 1), b"\xc1junk")
    bus.publish(keys.scan(fleet, 2), scan_payload(8))  # another robot's key: never subscribed
    run_loops([proc], timebase, until=timebase.now() + 1.9)
    assert len(agent.ticks) == 10
    assert np.diff(agent.ticks) == pytest.approx(0.2)  # 5 Hz on the agent's own clock
    assert agent.ticks[0] > 36000.0
    assert len(agent.scans) == 1 and isinstance(agent.scans[0][0], LidarSweep)
    assert agent.scans[0][0].seq == 7 and agent.scans[0][1] == pytest.approx(arrived)  # arrival on its clock
    assert [o.seq for o in agent.ops] == [5] and isinstance(agent.ops[0], OperatorInput)
    assert agent.received == {"scan/1": 1, "op/1": 1}
    assert proc.stats.dropped == 1 and proc.drops.counts == {"undecodable": 1}
    assert out.count(keys.cmd(fleet, 1)) == 10 and out.count(keys.telemetry(fleet, 1)) == 10


def test_the_agent_loop_drops_what_its_decoder_refuses_and_reports_it_in_telemetry():
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(1.0, 1.0), estimates=(True, False))
    timebase = SimTimebase()
    bus = InMemoryBus()
    tel = []
    bus.subscribe(
        keys.telemetry(cfg.fleet, 1), lambda k, p: tel.append(decoder_for_kind("telemetry", cfg.fleet).decode(k, p))
    )
    proc = AgentProcess(Agent(cfg), bus, SimClock(timebase), TickSchedule(5.0, 0.0, 0.0, start_s=0.0))
    key = keys.scan(cfg.fleet, 1)
    bad = [
        encode(
            Scan(
                robot=1, seq=0, stamp=0.0, angle_min=0.0, angle_increment=0.0, sweep_period=0.2, ranges=pack_f32([1.0])
            )
        ),
        encode(Scan(robot=1, seq=0, stamp=0.0, angle_min=0.0, angle_increment=0.1, sweep_period=0.2, ranges=b"abc")),
        encode(Scan(robot=1, seq=0, stamp=0.0, angle_min=0.0, angle_increment=0.1, sweep_period=0.2, ranges=b"")),
        encode(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.0, vy=0.0)),  # a valid message of the wrong kind
        encode(
            Scan(
                robot=2,
                seq=0,
                stamp=0.0,
                angle_min=0.0,
                angle_increment=0.1,
                sweep_period=0.2,
                ranges=pack_f32(np.ones(360)),
            )
        ),  # another robot's scan on robot 1's key
    ]
    for payload in bad:
        bus.publish(key, payload)
        proc.wake()  # one tick per sample: the newest-only inbox keeps just the last
    assert proc.stats.dropped == len(bad) and proc.stats.scans == 0
    assert isinstance(tel[-1], Telemetry) and tel[-1].dropped == len(bad) and tel[-1].scan_seq == -1


class FixedDrive:
    """Stands in for the friction compensator: the same ``drive`` every tick."""

    breakaway_m_s = 0.015

    def __init__(self, drive: Drive):
        self.drive = drive

    def command(self, velocity, dt):
        return self.drive


PULSE = Drive(np.array([0.015, 0.0]), 0.05)
"""A 15 mm/s pulse of 50 ms from each tick."""
DELAYED_PULSE = Drive(np.array([0.015, 0.0]), 0.05, 0.07)
"""The same pulse, starting 70 ms after each tick."""
PULSE_CONFIG = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(1.0, 1.0), estimates=(True, False))


def run_pulses(drive: Drive, seconds: float):
    """An agent process that sends ``drive`` every tick, on its own clock 3 % fast and 10 h
    ahead, for ``seconds`` of simulated time: the agent, the process, and every command it
    published with the simulated time it was published at."""
    cfg = PULSE_CONFIG
    timebase = SimTimebase()
    clock = SimClock(timebase, offset_s=36000.0, skew=0.03)
    bus = InMemoryBus()
    cmds = []
    decoder = decoder_for_kind("cmd", cfg.fleet)
    bus.subscribe(keys.cmd(cfg.fleet, 1), lambda k, p: cmds.append((timebase.now(), decoder.decode(k, p))))
    agent = RecordingAgent(cfg)
    agent.actuation = FixedDrive(drive)  # type: ignore[assignment]
    proc = AgentProcess(agent, bus, clock, TickSchedule(5.0, 0.0, 0.17, start_s=clock.now()))
    timebase.t = 0.1
    bus.publish(keys.scan(cfg.fleet, 1), scan_payload(6))
    run_loops([proc], timebase, until=timebase.now() + seconds)
    return agent, proc, cmds


def pulsing_agent(drive: Drive) -> Agent:
    """An agent (no process) whose compensator sends ``drive`` every tick, with a scan to use."""
    agent = Agent(PULSE_CONFIG)
    agent.actuation = FixedDrive(drive)  # type: ignore[assignment]
    agent.on_scan(S.scan(np.ones(360)), 0.0)
    return agent


def test_a_pulse_ends_with_a_stop_at_its_time_on_the_agents_own_clock():
    agent, proc, cmds = run_pulses(PULSE, 1.9)
    assert len(agent.ticks) == 10 and proc.stats.ticks == 10
    assert len(cmds) == 20  # each tick's pulse and the stop that ends it
    starts, stops = cmds[0::2], cmds[1::2]
    assert all((c.vx, c.vy) == (pytest.approx(0.015), 0.0) for _, c in starts)
    assert all((c.vx, c.vy) == (0.0, 0.0) for _, c in stops)
    # 50 ms after each tick on the agent's clock (3 % fast: 48.5 ms of simulated time)
    assert [c.stamp - s.stamp for (_, s), (_, c) in zip(starts, stops)] == pytest.approx([0.05] * 10)
    assert [b - a for (a, _), (b, _) in zip(starts, stops)] == pytest.approx([0.05 / 1.03] * 10)
    assert [c.seq for _, c in cmds] == list(range(20))
    assert agent.pulse_end is None


def test_a_tick_that_comes_before_the_pulse_ends_replaces_the_stop():
    agent = pulsing_agent(PULSE)
    agent.tick(1.0)
    assert agent.pulse_end == pytest.approx(1.05)
    agent.tick(1.03)  # a late pulse end is never sent: the new tick's own pulse ends at 1.08
    assert agent.pulse_end == pytest.approx(1.08)


def test_a_delayed_pulse_is_a_stop_then_the_pulse_then_a_stop_on_the_agents_own_clock():
    agent, proc, cmds = run_pulses(DELAYED_PULSE, 1.95)  # past the tenth stop
    assert len(agent.ticks) == 10 and proc.stats.ticks == 10
    assert len(cmds) == 30  # each tick's stop, its pulse and the stop that ends it
    at_tick, starts, stops = cmds[0::3], cmds[1::3], cmds[2::3]
    assert all((c.vx, c.vy) == (0.0, 0.0) for _, c in at_tick + stops)
    assert all((c.vx, c.vy) == (pytest.approx(0.015), 0.0) for _, c in starts)
    assert [c.stamp for _, c in at_tick] == pytest.approx(agent.ticks)
    # 70 ms and 120 ms after each tick on the agent's clock (3 % fast: less simulated time)
    assert [s.stamp - t.stamp for (_, t), (_, s) in zip(at_tick, starts)] == pytest.approx([0.07] * 10)
    assert [c.stamp - t.stamp for (_, t), (_, c) in zip(at_tick, stops)] == pytest.approx([0.12] * 10)
    assert [b - a for (a, _), (b, _) in zip(at_tick, starts)] == pytest.approx([0.07 / 1.03] * 10)
    assert [b - a for (a, _), (b, _) in zip(starts, stops)] == pytest.approx([0.05 / 1.03] * 10)
    assert [c.seq for _, c in cmds] == list(range(30))
    assert agent.next_command_at is None


def test_a_tick_before_a_delayed_pulse_starts_replaces_it_and_coasts_by_nothing():
    agent = pulsing_agent(DELAYED_PULSE)
    cmd, _ = agent.tick(1.0)
    assert (cmd.vx, cmd.vy) == (0.0, 0.0)
    assert agent.pulse_start == pytest.approx(1.07) and agent.pulse_end == pytest.approx(1.12)
    coasted = []
    agent.perception.predict = lambda v, dt: coasted.append((np.asarray(v).copy(), dt))  # type: ignore[method-assign]
    agent.tick(1.05)  # before the pulse started: the tracks coast by nothing
    np.testing.assert_allclose(coasted[-1][0] * coasted[-1][1], [0.0, 0.0], atol=1e-15)
    assert agent.pulse_start == pytest.approx(1.12) and agent.pulse_end == pytest.approx(1.17)
    agent.tick(1.14)  # 20 ms into the pulse: 0.3 mm
    np.testing.assert_allclose(coasted[-1][0] * coasted[-1][1], [0.015 * 0.02, 0.0], atol=1e-15)


def test_the_agent_dithers_its_pulses_the_same_way_for_the_same_seed():
    def delays(config):
        agent = Agent(config)
        return [agent.actuation.command(np.array([0.004, 0.0]), 0.2).delay_s for _ in range(20)]

    cfg = msgspec.structs.replace(PULSE_CONFIG, friction_compensation_m_s=0.015)
    assert delays(cfg) == delays(cfg)
    assert delays(cfg) != delays(msgspec.structs.replace(cfg, seed=cfg.seed + 1))
