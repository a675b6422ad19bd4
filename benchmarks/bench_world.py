"""CPU of the world loop alone, per robot, as the fleet grows; and the paper square's speed.

The world server (built as ``phalanx world`` and ``phalanx sim`` build it, publishing encoded
scans and truth onto an in-memory bus) advances ``--duration`` simulated seconds with every robot
commanded to move slowly: each robot sends a new VelocityCommand every 0.2 s on its own phase,
as its agent would, the world stepped to each command's time, the way the lock-step simulator
and the live world drive it. Fleets are the paper's square (4) and the lattice
``phalanx up --agents N`` builds beyond. For each N and sensor it prints the world's CPU per
simulated second (the share of a core the live world needs at that size), the same per robot,
and the CPU per scan.

    .venv/bin/python benchmarks/bench_world.py [--agents 16 64 128 256] [--duration 10] [--repeat 1] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

from phalanx.build import build_world
from phalanx.clock import SimClock, SimTimebase
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the scripted drive lives with the tests
from tests.world import scripted  # noqa: E402

SPEED_M_S = 0.03


def fleet(agents: int, sensor: str) -> Scenario:
    """The paper's square (4 robots) or the lattice ``phalanx up --agents N`` makes."""
    return scripted.fleet(agents, [f'sensor="{sensor}"'])


def run(scenario: Scenario, duration_s: float) -> tuple[float, int]:
    """CPU seconds of ``duration_s`` [s] of the world loop under scripted commands, and the scans."""
    server = build_world(scenario, InMemoryBus(), SimClock(SimTimebase()))
    start = time.process_time()
    scripted.drive(server, scenario, duration_s, speed_m_s=SPEED_M_S)
    return time.process_time() - start, server.stats.scans


def main(agents: list[int], duration_s: float, repeat: int, profile: bool) -> None:
    print(f"world loop alone, {duration_s:g} simulated s, best of {repeat} (CPU: user + system of this process)")
    print("| N | sensor | world CPU (share of a core) | per robot | per scan |")
    print("|---|---|---|---|---|")
    for n in agents:
        for sensor in ("lidar", "ideal"):
            scenario = fleet(n, sensor)
            prof = cProfile.Profile() if profile else None
            if prof is not None:
                prof.enable()
            cpu, scans = min(run(scenario, duration_s) for _ in range(repeat))
            if prof is not None:
                prof.disable()
                pstats.Stats(prof).sort_stats("tottime").print_stats(12)
            share = cpu / duration_s
            print(
                f"| {n} | {sensor} | {100 * share:.1f} % | {100 * share / n:.3f} % | {1e6 * cpu / max(scans, 1):.0f} us |",
                flush=True,
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[16, 64, 128, 256], help="fleet sizes")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--repeat", type=int, default=1, help="runs per row; the least CPU is reported")
    parser.add_argument("--profile", action="store_true", help="print the top of a cProfile run per row")
    args = parser.parse_args()
    main(args.agents, args.duration, max(1, args.repeat), args.profile)
