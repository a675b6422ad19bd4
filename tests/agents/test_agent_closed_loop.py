"""Three agents close the loop through a minimal kinematic world written here from scratch.

Each robot has its own heading, range bias, clock offset, skew and jitter; its LIDAR scan is cast
analytically in its own body frame. Nothing is shared between the agents. The triangle must
settle where each edge's controlling end reads the desired distance, and each estimator must
converge to the bias difference of its edge (``muhat -> rho - d``).
"""

import math

import numpy as np

from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.clock import ClockModel
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import unpack_f32
from tests.agents import synthetic as S

SIDE = 1.0
EDGES = [(1, 2), (2, 3), (1, 3)]
ESTIMATOR = {(1, 2): 1, (1, 3): 1, (2, 3): 2}  # robot 1 controls nothing, 2 controls one edge, 3 two
BIAS = {1: 0.004, 2: -0.003, 3: 0.002}
HEADING = {1: 0.7, 2: -2.1, 3: 2.9}
CLOCK = {1: (36000.0, 0.02, 0.01), 2: (120.0, -0.03, 0.008), 3: (-5000.0, 0.01, 0.012)}
START = {1: np.array([0.04, -0.03]), 2: np.array([1.05, 0.02]), 3: np.array([0.45, 0.9])}


def body(robot, vec):
    h = HEADING[robot]
    c, s = math.cos(h), math.sin(h)
    return np.array([c * vec[0] + s * vec[1], -s * vec[0] + c * vec[1]])


def world_from_body(robot, vec):
    h = HEADING[robot]
    c, s = math.cos(h), math.sin(h)
    return np.array([c * vec[0] - s * vec[1], s * vec[0] + c * vec[1]])


def config(robot, rng):
    nbrs = [j for e in EDGES for j in e if robot in e and j != robot]
    guess = [tuple(body(robot, START[j] - START[robot]) + rng.uniform(-0.08, 0.08, 2)) for j in nbrs]
    est = [ESTIMATOR[tuple(sorted((robot, j)))] == robot for j in nbrs]
    offset, skew, jitter = CLOCK[robot]
    return AgentConfig(
        fleet="loop",
        robot=robot,
        neighbors=nbrs,
        edges=[tuple(sorted((robot, j))) for j in nbrs],
        distances_m=[SIDE] * len(nbrs),
        estimates=est,
        guess_m=guess,
        kappa=1.0,
        c=1.0,
        rate_hz=5.0,
        clock_offset_s=offset,
        clock_skew=skew,
        clock_jitter_s=jitter,
        tick_phase_s=0.05 * robot,
        lost_timeout_s=2.0,
        gate_m=0.3,
        sensor="lidar",
        sensor_radius_m=S.RADIUS,
        max_range_m=6.0,
        seed=robot,
    )


def test_three_agents_form_the_triangle_and_calibrate_without_sharing_anything():
    rng = np.random.default_rng(4)
    pos = {i: START[i].copy() for i in START}
    vel = {i: np.zeros(2) for i in START}
    agents, clocks, schedules, next_tick = {}, {}, {}, {}
    for i in START:
        cfg = config(i, rng)
        agents[i] = Agent(cfg)
        clocks[i] = ClockModel(cfg.clock_offset_s, cfg.clock_skew)
        schedules[i] = TickSchedule.for_agent(cfg, start_s=clocks[i].local(0.0))
        next_tick[i] = clocks[i].base(schedules[i].next())
    scan_period = 0.2
    next_scan = {1: 0.03, 2: 0.11, 3: 0.17}
    seq = {i: 0 for i in START}
    t = 0.0
    duration = 30.0
    last = {}
    while t < duration:
        t_next = min(min(next_tick.values()), min(next_scan.values()))
        for i in pos:
            pos[i] = pos[i] + vel[i] * (t_next - t)
        t = t_next
        for i in START:
            if next_scan[i] == t:
                others = [body(i, pos[j] - pos[i]) for j in START if j != i]
                ranges = S.cast([(c, S.RADIUS) for c in others])
                ranges = np.where(ranges > 0, ranges + BIAS[i], 0.0)
                agents[i].on_scan(S.scan(ranges, robot=i, seq=seq[i], stamp=t), clocks[i].local(t))
                seq[i] += 1
                next_scan[i] = t + scan_period
            if next_tick[i] == t:
                cmd, tel = agents[i].tick(clocks[i].local(t))
                vel[i] = world_from_body(i, (cmd.vx, cmd.vy))
                last[i] = tel
                next_tick[i] = clocks[i].base(schedules[i].next())
    for a, b in EDGES:
        controller = b if ESTIMATOR[(a, b)] == a else a
        estimator = a if controller == b else b
        # the controlling end reads the desired distance: the true distance is d - its bias
        assert abs(np.linalg.norm(pos[a] - pos[b]) - (SIDE - BIAS[controller])) < 5e-4
        tel = last[estimator]
        k = tel.neighbors.index(controller)
        assert tel.estimates[k]
        assert abs(unpack_f32(tel.muhat)[k] - (BIAS[estimator] - BIAS[controller])) < 5e-4
    assert all(all(tel.tracked) for tel in last.values())
    assert max(np.hypot(*v) for v in vel.values()) < 2e-3  # at rest: no drift
