"""Real-time factor of the lock-step simulator on the paper's square, LIDAR and ideal sensor.

    python benchmarks/bench_sim.py [--duration 300] [--repeat 3] [--record]

Prints simulated seconds per wall second (best of N). Target on a 2-core machine: 300 simulated
seconds with the LIDAR in under 3 s (a real-time factor above 100).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from phalanx.scenario import load_scenario
from phalanx.sim.lockstep import run_lockstep

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_static_calibrated.toml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--record", action="store_true", help="also write the MCAP recording (as `phalanx sim` does)")
    args = ap.parse_args()
    print(f"lock-step simulator, paper square (4 robots), {args.duration:g} simulated s, best of {args.repeat}")
    for sensor in ("lidar", "ideal"):
        scn = load_scenario(EXAMPLE, [f"sensor={sensor}"])
        best = float("inf")
        ticks = 0
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as d:
                out = Path(d) / "run.mcap" if args.record else None
                t0 = time.perf_counter()
                result = run_lockstep(scn, args.duration, out)
                best = min(best, time.perf_counter() - t0)
                ticks = sum(result.ticks.values())
        print(f"  {sensor:5s}: {best:6.2f} s wall, real-time factor {args.duration / best:7.1f}, "
              f"{ticks} agent ticks, {best / ticks * 1e6:6.1f} us per agent tick all in"
              f"{' (recording)' if args.record else ''}")


if __name__ == "__main__":
    main()
