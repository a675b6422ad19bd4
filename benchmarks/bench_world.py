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
import math
import pstats
import time

from phalanx.build import build_world
from phalanx.clock import SimClock, SimTimebase
from phalanx.runtime.supervisor import fleet_size_overrides
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import VelocityCommand

EXAMPLE = "paper_static_calibrated"
COMMAND_PERIOD_S = 0.2
SPEED_M_S = 0.03


def fleet(agents: int, sensor: str) -> Scenario:
    """The paper's square (4 robots) or the lattice ``phalanx up --agents N`` makes."""
    overrides = [f'sensor="{sensor}"']
    if agents == 4:
        return load_scenario(EXAMPLE, overrides)
    scenario = fleet_size_overrides(EXAMPLE, overrides, agents)[1]
    assert isinstance(scenario, Scenario)
    return scenario


def run(scenario: Scenario, duration_s: float) -> tuple[float, int]:
    """CPU seconds of ``duration_s`` [s] of the world loop under scripted commands, and the scans."""
    server = build_world(scenario, InMemoryBus(), SimClock(SimTimebase()))
    n = scenario.n
    next_cmd = [r.tick_phase_s % COMMAND_PERIOD_S for r in scenario.robots]
    cmd_keys = [keys.cmd(scenario.fleet, i + 1) for i in range(n)]
    seq = [0] * n
    start = time.process_time()
    while (t := min(next_cmd)) <= duration_s:
        server.step(t)
        i = next_cmd.index(t)
        angle = 0.3 * t + i
        seq[i] += 1
        cmd = VelocityCommand(
            robot=i + 1, seq=seq[i], stamp=t, vx=SPEED_M_S * math.cos(angle), vy=SPEED_M_S * math.sin(angle)
        )
        server.receive(cmd_keys[i], encode(cmd))
        next_cmd[i] += COMMAND_PERIOD_S
    server.step(duration_s)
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
