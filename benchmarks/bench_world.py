"""Wall time of the world model alone on the paper's default scenario.

Advances 300 simulated seconds (``--duration``) with every robot commanded to move slowly: each
robot gets a new VelocityCommand every 0.2 s on its own phase, as its agent would send one, a
truth sample is taken at ``world.truth_rate_hz``, and the world is advanced event by event
(next command, truth sample or scan, whichever comes first), the way the lock-step simulator
drives it. Runs the LIDAR and the ideal sensor and prints the wall
time and the real-time factor of each.

    .venv/bin/python benchmarks/bench_world.py [--duration 300] [--repeat 3] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time

import msgspec
import numpy as np

from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import ScenarioFile
from phalanx.wire.messages import VelocityCommand
from phalanx.world.model import World

COMMAND_PERIOD_S = 0.2
SPEED_M_S = 0.03


def run(sensor: str, duration_s: float) -> tuple[float, int, int]:
    """Advance the paper scenario ``duration_s`` [s] with ``sensor``; returns (wall s, scans, advance calls)."""
    scenario = resolve(msgspec.structs.replace(ScenarioFile(), sensor=sensor))
    world = World(scenario, np.random.default_rng(scenario.seed))
    n = scenario.n
    next_cmd = [r.tick_phase_s % COMMAND_PERIOD_S for r in scenario.robots]
    truth_dt = 1.0 / scenario.world.truth_rate_hz
    next_truth = 0.0
    seq = [0] * n
    scans = calls = 0
    start = time.perf_counter()
    while world.time < duration_s:
        t_cmd = min(next_cmd)
        until = min(t_cmd, next_truth, world.next_scan_time(), duration_s)
        scans += len(world.advance(until))
        calls += 1
        if until == next_truth:
            world.truth()
            next_truth += truth_dt
        if until == t_cmd:
            i = next_cmd.index(t_cmd)
            angle = 0.3 * until + i
            seq[i] += 1
            world.apply_command(
                VelocityCommand(
                    robot=i + 1, seq=seq[i], stamp=until, vx=SPEED_M_S * math.cos(angle), vy=SPEED_M_S * math.sin(angle)
                )
            )
            next_cmd[i] += COMMAND_PERIOD_S
    return time.perf_counter() - start, scans, calls


def main(duration_s: float, repeat: int, profile: bool) -> None:
    for sensor in ("lidar", "ideal"):
        if profile:
            prof = cProfile.Profile()
            prof.enable()
        walls = []
        for _ in range(repeat):
            wall, scans, calls = run(sensor, duration_s)
            walls.append(wall)
        if profile:
            prof.disable()
            pstats.Stats(prof).sort_stats("tottime").print_stats(15)
        best = min(walls)
        print(
            f"{sensor:6s} {duration_s:.0f} s simulated in {best:.3f} s wall, best of {repeat} "
            f"(median {sorted(walls)[len(walls) // 2]:.3f} s; real-time factor {duration_s / best:.0f}x; "
            f"{scans} scans, {calls} advance calls, {1e6 * best / calls:.1f} us per call)"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0, help="simulated time [s]")
    parser.add_argument("--repeat", type=int, default=3, help="runs per sensor; the best wall time is reported")
    parser.add_argument("--profile", action="store_true", help="print the top of a cProfile run")
    args = parser.parse_args()
    main(args.duration, max(1, args.repeat), args.profile)
