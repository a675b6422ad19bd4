"""Per-tick CPU time of one agent: robot 1 with 3 neighbours, a 360-beam scan with clutter.

Every tick gets a fresh scan (0.2 % range noise, occasional chassis spikes) of three neighbour
housings in an office corner (two walls, a table, a round post), as at 5 Hz on the paper's
platform. Prints the median and the 99th percentile of ``Agent.tick`` plus ``on_scan`` and of
the perception stage alone, as this thread's CPU time (``time.thread_time_ns``: not inflated by
preemption on a busy machine). Target: median under 0.5 ms.

    .venv/bin/python benchmarks/bench_agent.py [--ticks N] [--seed S]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from phalanx.agents.agent import Agent
from phalanx.agents.circles import PerceptionParams, ScanGeometry, detect_circles
from phalanx.agents.inputs import operator_input, scan_input
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import OperatorCommand, Scan, pack_f32

BEAMS = 360
INCREMENT = 2 * math.pi / BEAMS
ANGLE_MIN = -math.pi
RADIUS = 0.035
NEIGHBOURS = np.array([(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])


def _segments():
    walls = [((-2.0, -1.5), (4.0, -1.5)), ((4.0, -1.5), (4.0, 3.0))]
    c, s = math.cos(0.3), math.sin(0.3)
    half = ((0.4, 0.25), (-0.4, 0.25), (-0.4, -0.25), (0.4, -0.25))  # a 0.8 x 0.5 m table
    corners = [np.array((-1.2, 0.5)) + (c * x - s * y, s * x + c * y) for x, y in half]
    return walls + [(corners[i], corners[(i + 1) % 4]) for i in range(4)]


def cast(centers, segments, circles=()) -> np.ndarray:
    """Ranges (BEAMS,) [m] from the origin to housings, extra circles and segments; 0 = no return."""
    a = ANGLE_MIN + INCREMENT * np.arange(BEAMS)
    u = np.column_stack((np.cos(a), np.sin(a)))
    best = np.full(BEAMS, np.inf)
    for center, radius in [(c, RADIUS) for c in centers] + list(circles):
        c = np.asarray(center, dtype=float)
        proj = u @ c
        disc = radius**2 - (c @ c - proj**2)
        t = np.where(disc >= 0, proj - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        best = np.minimum(best, np.where(t > 0, t, np.inf))
    for p, q in segments:
        p, e = np.asarray(p, dtype=float), np.asarray(q, dtype=float) - np.asarray(p, dtype=float)
        det = -u[:, 0] * e[1] + u[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-p[0] * e[1] + p[1] * e[0]) / det
            s = (u[:, 0] * p[1] - u[:, 1] * p[0]) / det
        best = np.minimum(best, np.where((np.abs(det) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1), t, np.inf))
    return np.where(best <= 6.0, best, 0.0)


def config() -> AgentConfig:
    return AgentConfig(
        fleet="bench",
        robot=1,
        neighbors=[2, 3, 4],
        edges=[(1, 2), (1, 3), (1, 4)],
        distances_m=[1.0, math.sqrt(2.0), 1.0],
        estimates=[True, False, True],
        guess_m=[(1.05, 0.08), (0.93, 1.06), (-0.07, 0.95)],
        kappa=1.0,
        c=1.0,
        rate_hz=5.0,
        clock_offset_s=36000.0,
        clock_skew=0.01,
        clock_jitter_s=0.0,
        tick_phase_s=0.0,
        lost_timeout_s=2.0,
        gate_m=0.3,
        sensor="lidar",
        sensor_radius_m=RADIUS,
        max_range_m=6.0,
        seed=1,
    )


def main(ticks: int = 5000, seed: int = 1) -> None:
    rng = np.random.default_rng(seed)
    clean = cast(NEIGHBOURS, _segments(), circles=[((-1.0, -0.6), 0.1)])
    scans = []
    for k in range(min(ticks, 500)):
        r = clean * (1.0 + 0.002 * rng.standard_normal(BEAMS))
        spikes = rng.random(BEAMS) < 0.02
        r = np.where(spikes & (r > 0.3), r - 0.15, r)
        scans.append(
            Scan(
                robot=1,
                seq=k,
                stamp=0.2 * k,
                angle_min=ANGLE_MIN,
                angle_increment=INCREMENT,
                sweep_period=0.2,
                ranges=pack_f32(r),
            )
        )
    agent = Agent(config())
    zero = pack_f32([0.0, 0.0, 0.0])
    agent.on_operator(
        operator_input(
            OperatorCommand(
                robot=1, seq=1, neighbors=[2, 3, 4], sigma_translation=zero, sigma_rotation=zero, sigma_scaling=zero
            )
        ),
        36000.0,
    )
    tick_times = np.empty(ticks)
    now = 36000.0
    for k in range(ticks):
        scan = scans[k % len(scans)]
        t0 = time.thread_time_ns()
        agent.on_scan(scan_input(scan), now)
        agent.tick(now + 0.01)
        tick_times[k] = (time.thread_time_ns() - t0) * 1e-9
        agent.perception.track[:] = NEIGHBOURS  # the scans repeat; keep the tracks where they are
        now += 0.2

    geo = ScanGeometry(ANGLE_MIN, INCREMENT, BEAMS)
    params = PerceptionParams(sensor_radius_m=RADIUS)
    ranges = [np.frombuffer(s.ranges, dtype="<f4") for s in scans]
    detect_times = np.empty(ticks)
    for k in range(ticks):
        r = ranges[k % len(ranges)]
        t0 = time.thread_time_ns()
        detect_circles(r, geo, params, near=NEIGHBOURS, near_radius_m=0.3)
        detect_times[k] = (time.thread_time_ns() - t0) * 1e-9

    def line(name, x):
        us = x * 1e6
        return (
            f"{name:<28s} median {np.median(us):7.1f} us   p99 {np.percentile(us, 99):7.1f} us   max {us.max():8.1f} us"
        )

    print(f"agent: 3 neighbours, {BEAMS}-beam scans, {ticks} ticks (numpy {np.__version__})")
    print(line("on_scan + tick", tick_times[10:]))
    print(line("perception (detect_circles)", detect_times[10:]))
    verdict = "meets" if np.median(tick_times[10:]) < 0.5e-3 else "MISSES"
    print(f"target: median under 500 us per tick -> {verdict}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000, help="ticks to time (default 5000)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the scan noise (default 1)")
    args = parser.parse_args()
    main(args.ticks, args.seed)
