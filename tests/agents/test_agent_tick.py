"""The Agent contract: inputs, newest-scan-only, operator seq handling, telemetry, counters."""

import math

import numpy as np
import pytest

from phalanx.agents.agent import Agent
from phalanx.agents.inputs import operator_input
from phalanx.scenario.limits import LimitsSpec
from phalanx.wire.messages import OperatorCommand, pack_f32, unpack_f32
from tests.agents import synthetic as S

TRUTH = np.array([(1.02, 0.03), (0.98, 1.01), (-0.02, 0.99)])  # robots 2, 3, 4 [m; robot 1's frame]
GUESS = ((1.08, -0.05), (0.9, 1.1), (0.05, 0.93))


def lidar(centers=TRUTH, seq=0, robot=1, **kw):
    return S.scan(S.cast([(c, S.RADIUS) for c in centers], [((-2.0, -1.5), (4.0, -1.5))]), robot=robot, seq=seq, **kw)


class StepTimer:
    """A fake CPU timer: every reading is 1 ms after the previous one."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 0.001
        return self.t


def agent(**kw):
    cfg = S.config(guess=GUESS, distances=(1.0, math.sqrt(2.0), 1.0), estimates=(True, False, True), **kw)
    return Agent(cfg, timer=StepTimer())


def op(seq, translation=(0.0, 0.0, 0.0), neighbors=(2, 3, 4), robot=1, **kw):
    zero = pack_f32([0.0] * len(neighbors))
    return operator_input(
        OperatorCommand(
            robot=robot,
            seq=seq,
            neighbors=list(neighbors),
            sigma_translation=pack_f32(translation),
            sigma_rotation=zero,
            sigma_scaling=zero,
            **kw,
        )
    )


def test_a_tick_before_any_scan_commands_zero():
    a = agent()
    a.on_operator(op(1, translation=(0.3, 0.3, 0.3)), 5.0)
    cmd, tel = a.tick(5.0)
    assert (cmd.robot, cmd.seq, cmd.stamp, cmd.vx, cmd.vy) == (1, 0, 5.0, 0.0, 0.0)
    assert tel.scan_seq == -1 and tel.tracked == [False, False, False]
    np.testing.assert_array_equal(unpack_f32(tel.ranges), [0.0, 0.0, 0.0])
    assert tel.tick_period == 0.0


def test_the_command_follows_the_scan_and_telemetry_reports_it():
    a = agent()
    a.on_scan(lidar(seq=17), now=100.0)
    cmd, tel = a.tick(100.05)
    ranges = unpack_f32(tel.ranges)
    np.testing.assert_allclose(ranges, np.hypot(TRUTH[:, 0], TRUTH[:, 1]), atol=1e-3)
    np.testing.assert_allclose(unpack_f32(tel.bearings), np.arctan2(TRUTH[:, 1], TRUTH[:, 0]), atol=1e-3)
    # the law by hand: zhat = -truth / |truth|, u = sum zhat (-(rho - d)), muhat still 0 on the first tick
    d = np.array([1.0, math.sqrt(2.0), 1.0])
    rho = np.hypot(TRUTH[:, 0], TRUTH[:, 1])
    u = ((-(rho - d))[:, None] * (-TRUTH / rho[:, None])).sum(axis=0)
    assert (cmd.vx, cmd.vy) == pytest.approx(tuple(u), abs=2e-3)
    assert (tel.vx, tel.vy) == (cmd.vx, cmd.vy)
    np.testing.assert_allclose(unpack_f32(tel.errors), rho - d, atol=1e-3)
    assert tel.neighbors == [2, 3, 4] and tel.estimates == [True, False, True] and tel.tracked == [True] * 3
    assert tel.scan_seq == 17
    assert tel.scan_age == pytest.approx(0.05)
    assert tel.stamp == 100.05 and tel.seq == cmd.seq == 0
    assert tel.compute_time == pytest.approx(0.001)
    assert tel.scale == 1.0 and tel.operator_seq == -1


def test_periods_ages_and_estimates_come_from_the_agents_own_clock():
    a = agent()
    a.on_scan(lidar(seq=1, stamp=5.0), now=7000.0)  # the world's stamp (5.0) is never used
    a.tick(7000.1)
    a.on_scan(lidar(seq=2, stamp=5.2), now=7000.25)
    _, tel = a.tick(7000.3)
    assert tel.tick_period == pytest.approx(0.2)
    assert tel.scan_age == pytest.approx(0.05)
    muhat = unpack_f32(tel.muhat)
    rho = np.hypot(TRUTH[:, 0], TRUTH[:, 1])
    d = np.array([1.0, math.sqrt(2.0), 1.0])
    # one estimator step of dt = 0.2 from 0 on the edges robot 1 estimates, 0 elsewhere
    expected = np.where([True, False, True], (rho - d) * (1 - math.exp(-0.2)), 0.0)
    np.testing.assert_allclose(muhat, expected, atol=1e-4)


def test_only_the_newest_scan_is_used():
    a = agent()
    a.on_scan(lidar(seq=1), 1.0)
    moved = TRUTH + (0.05, 0.0)
    a.on_scan(lidar(moved, seq=2), 1.1)
    _, tel = a.tick(1.2)
    assert tel.scan_seq == 2
    np.testing.assert_allclose(unpack_f32(tel.ranges), np.hypot(moved[:, 0], moved[:, 1]), atol=1e-3)
    assert tel.scan_age == pytest.approx(0.1)
    # no new scan: the held measurement keeps its age
    _, tel = a.tick(1.4)
    assert tel.scan_seq == 2 and tel.scan_age == pytest.approx(0.3)


def test_a_neighbour_missing_from_the_scan_reads_zero_but_stays_tracked_while_coasting():
    a = agent(lost_timeout_s=0.5)
    a.on_scan(lidar(seq=1), 0.0)
    a.tick(0.0)
    a.on_scan(lidar(TRUTH[[0, 2]], seq=2), 0.2)
    _, tel = a.tick(0.2)
    assert unpack_f32(tel.ranges)[1] == 0.0 and unpack_f32(tel.errors)[1] == 0.0
    assert tel.tracked == [True, True, True]
    a.on_scan(lidar(TRUTH[[0, 2]], seq=3), 0.6)
    _, tel = a.tick(0.6)
    assert tel.tracked == [True, False, True]


def test_scans_for_another_robot_are_dropped_and_transport_drops_counted():
    a = agent()
    a.on_scan(lidar(robot=2), 0.0)
    a.note_dropped()  # what the transport's decoder dropped (tests/agents/test_agent_process.py)
    cmd, tel = a.tick(0.1)
    assert tel.dropped == 2
    assert tel.scan_seq == -1 and (cmd.vx, cmd.vy) == (0.0, 0.0)


def test_operator_commands_are_taken_by_seq_and_mismatches_counted():
    a = agent()
    a.on_scan(lidar(), 0.0)
    a.on_operator(op(5, translation=(0.1, 0.0, 0.0)), 0.0)
    a.on_operator(op(5, translation=(0.9, 0.9, 0.9)), 0.1)  # republished: still in force, ignored
    a.on_operator(op(4, translation=(0.9, 0.9, 0.9)), 0.1)  # late: ignored
    a.on_operator(op(6, neighbors=(2, 3, 7)), 0.1)  # not this robot's neighbours: dropped
    a.on_operator(op(7, robot=2), 0.1)  # not this robot: dropped
    _, tel = a.tick(0.2)
    assert tel.operator_seq == 5 and tel.dropped == 2
    np.testing.assert_allclose(a.controller.sigma_at(1.0, 0.0), [0.1, 0.0, 0.0], atol=1e-7)
    a.on_operator(op(6, translation=(0.0, 0.2, 0.0)), 0.3)
    _, tel = a.tick(0.4)
    assert tel.operator_seq == 6
    np.testing.assert_allclose(a.controller.sigma_at(1.0, 0.0), [0.0, 0.2, 0.0], atol=1e-7)


def test_the_scale_in_telemetry_ramps_on_the_agents_clock():
    a = agent(limits=LimitsSpec(max_scale_rate=1.0, max_scale=2.0), operator_lease_s=5.0)
    a.on_scan(lidar(), 500.0)
    a.on_operator(op(1, scale=1.0, scale_target=2.0, scale_rate=0.5), 500.0)
    assert a.tick(500.0)[1].scale == pytest.approx(1.0)
    assert a.tick(501.0)[1].scale == pytest.approx(1.5)
    assert a.tick(503.0)[1].scale == pytest.approx(2.0)


def test_received_counters_are_reported():
    a = agent()
    for key in ("scan/1", "scan/1", "op/1"):
        a.note_received(key)
    _, tel = a.tick(0.0)
    assert tel.received == {"scan/1": 2, "op/1": 1}
    a.note_received("scan/1")
    assert tel.received == {"scan/1": 2, "op/1": 1}  # telemetry holds a snapshot
    _, tel = a.tick(0.2)
    assert tel.received["scan/1"] == 3
    assert tel.seq == 1


def test_the_ideal_sensor_drives_the_same_agent():
    a = Agent(S.config(guess=GUESS, sensor="ideal", distances=(1.0, 1.0, 1.0)), timer=StepTimer())
    a.on_scan(S.range_bearing(1, [3, 2, 4], TRUTH[[1, 0, 2]]), 0.0)
    cmd, tel = a.tick(0.0)
    rho = np.hypot(TRUTH[:, 0], TRUTH[:, 1])
    np.testing.assert_allclose(unpack_f32(tel.ranges), rho, rtol=1e-6)
    u = ((-(rho - 1.0))[:, None] * (-TRUTH / rho[:, None])).sum(axis=0)
    assert (cmd.vx, cmd.vy) == pytest.approx(tuple(u), abs=1e-6)
