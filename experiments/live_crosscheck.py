"""Three points of the delay map under `phalanx up` and in the simulator, with the same network
model: one inside the region that holds, one on its boundary, one outside (docs/REPRODUCTION.md).

    python experiments/live_crosscheck.py [--duration 60] [--out runs/crosscheck]

Each point runs the paper's square with the ideal sensor, its gain and its scan delay, as
separate processes through a router on 127.0.0.1 (wall time) and lock-stepped (simulated time,
the same seed), and prints both final shape errors and whether each settled.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
from pathlib import Path

from phalanx import api

POINTS = {  # name: (kappa [1/s], scan delay [s])
    "inside": (1.0, 0.2),
    "boundary": (0.9, 0.4),
    "outside": (1.76, 0.44),
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per run (wall and simulated)")
    parser.add_argument("--out", type=Path, default=Path("runs/crosscheck"))
    args = parser.parse_args()
    for name, (kappa, delay) in POINTS.items():
        overrides = {"sensor": "ideal", "gains.kappa": kappa, "network.scan.delay_s": delay}
        sets = [a for s in api.overrides_to_sets(overrides) for a in ("--set", s)]
        run_dir = args.out / name
        record = run_dir.with_suffix(".mcap")
        argv = [sys.executable, "-m", "phalanx", "-q", "up", "paper_static_calibrated", "--port", str(free_port())]
        argv += ["--run-dir", str(run_dir), "--record", str(record), "--no-scans", "--no-status", "--force"]
        subprocess.run([*argv, "--duration", str(args.duration), *sets], check=False, capture_output=True)
        live = json.loads(record.with_suffix(".report.json").read_text())
        sim = api.run("paper_static_calibrated", overrides=overrides, duration=args.duration)
        print(
            f"{name:<9} kappa {kappa:<5g} delay {delay:<5g} s  live: final {live['final_shape_error_m'] * 1e3:8.1f} mm "
            f"settled {live['settling_time_s'] is not None!s:<5}  sim: final {sim.final_shape_error_m * 1e3:8.1f} mm "
            f"settled {sim.settled}",
            flush=True,
        )


if __name__ == "__main__":
    main()
