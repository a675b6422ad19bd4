"""A sweep's throughput beside a single run's loop speed, measured in the same call.

First one run of the sweep's run length (the paper's square, ideal sensor) in this process
(``phalanx.api.run``, no recording: what each sweep run does), then a sweep of ``--runs``
such runs on a local process pool of ``--jobs`` processes (default: one per core), the pool
started inside the timing. Prints both rates, their ratio to ``jobs`` x the single-run rate
(target: at least 0.8) and the per-run overhead, (sweep time x jobs / runs) - single run time
(target: under 50 ms). On a machine others load too the ratio falls; say so when quoting it.

    .venv/bin/python benchmarks/bench_sweep.py [--runs N] [--duration S] [--jobs J]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from phalanx import api
from phalanx.sweep.runner import executor_for, run_sweep
from phalanx.sweep.spec import parse_sweep

SWEEP = """
scenario = "paper_static_calibrated"
duration_s = {duration}
seeds = {runs}
[set]
sensor = "ideal"
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16, help="runs in the sweep")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes in the pool")
    args = parser.parse_args()
    overrides = {"sensor": "ideal"}
    api.run("paper_static_calibrated", overrides=overrides, duration=2.0)  # imports and caches warm
    start = time.perf_counter()
    api.run("paper_static_calibrated", overrides=overrides, duration=args.duration)
    single = time.perf_counter() - start
    sweep = parse_sweep(SWEEP.format(duration=args.duration, runs=args.runs))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with executor_for(jobs=args.jobs) as pool:
            result = run_sweep(sweep, Path(tmp), pool)
        wall = time.perf_counter() - start
    if result.failed:
        raise SystemExit(f"{result.failed} runs failed; see {result.table}")
    single_rate = 1.0 / single
    sweep_rate = args.runs / wall
    ratio = sweep_rate / (args.jobs * single_rate)
    overhead = wall * args.jobs / args.runs - single
    load = os.getloadavg()[0]
    print(f"single run: {args.duration:g} simulated s in {single:.2f} s ({args.duration / single:.1f}x real time)")
    print(f"sweep: {args.runs} runs on {args.jobs} processes in {wall:.2f} s = {sweep_rate:.3f} runs/s")
    print(f"ratio to {args.jobs} x the single-run rate: {ratio:.2f} (target >= 0.8)")
    print(
        f"per-run overhead: {overhead * 1e3:.0f} ms (target < 50 ms); load average {load:.1f} on {os.cpu_count()} cores"
    )


if __name__ == "__main__":
    main()
