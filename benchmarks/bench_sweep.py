"""A sweep's throughput beside a single run's loop speed, measured in the same call.

In order, all in this one call:

1. one run of the sweep's run length (the paper's square, ideal sensor) in this process
   (``phalanx.api.run``, no recording: what each sweep run does): the single-run rate;
2. a run of 0.2 simulated seconds, the same way: a run's fixed cost (resolving the scenario,
   building the fleet, the report), which every run pays whatever its length;
3. the local pool of ``--jobs`` processes started (spawned, Phalanx imported in each): the pool's
   start, paid once per sweep;
4. a sweep of ``--runs`` such runs on that warm pool: its rate, the ratio to ``jobs`` x the
   single-run rate (target: at least 0.8) and the per-run overhead, (sweep time x jobs / runs) -
   single run time (target: under 50 ms); then the same with the pool's start counted in;
5. what the workers' runs took on average (the table's ``wall_s``) against the single run: how
   much slower a run is on a busy pool than alone, which is the machine's load, not the pool's.

This process runs with one BLAS thread, as the pool's workers do (``phalanx.sweep.runner.
WORKER_ENVIRON``), so the single run and the sweep's runs are the same work. On a machine that
others load too the ratios fall; the load average is printed beside them.

    .venv/bin/python benchmarks/bench_sweep.py [--runs N] [--duration S] [--jobs J]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path
from threading import Barrier

from phalanx.sweep.runner import WORKER_ENVIRON

for _name, _value in WORKER_ENVIRON.items():  # before numpy loads: this process as a worker is
    os.environ.setdefault(_name, _value)

from phalanx import api  # noqa: E402 - after the environment above
from phalanx.sweep.runner import executor_for, run_sweep  # noqa: E402
from phalanx.sweep.spec import parse_sweep  # noqa: E402
from phalanx.sweep.table import read_table  # noqa: E402

SWEEP = """
scenario = "paper_static_calibrated"
duration_s = {duration}
seeds = {runs}
[set]
sensor = "ideal"
"""

OVERRIDES = {"sensor": "ideal"}
SHORT_S = 0.2


def timed_run(duration_s: float) -> float:
    start = time.perf_counter()
    api.run("paper_static_calibrated", overrides=OVERRIDES, duration=duration_s)
    return time.perf_counter() - start


def warm_worker(started: Barrier) -> int:
    """Wait until every worker runs this: then all have started and imported Phalanx (the
    sweep's module), and none ran two of them."""
    started.wait(timeout=600)
    return os.getpid()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16, help="runs in the sweep")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes in the pool")
    args = parser.parse_args()
    timed_run(2.0)  # imports and caches warm
    single = timed_run(args.duration)
    fixed = statistics.median(timed_run(SHORT_S) for _ in range(5))
    sweep = parse_sweep(SWEEP.format(duration=args.duration, runs=args.runs))
    with tempfile.TemporaryDirectory() as tmp:
        with multiprocessing.get_context("spawn").Manager() as manager:
            started = manager.Barrier(args.jobs)  # the manager's own start is not the pool's
            start = time.perf_counter()
            with executor_for(jobs=args.jobs) as pool:
                pids = {f.result() for f in [pool.submit(warm_worker, started) for _ in range(args.jobs)]}
                pool_start = time.perf_counter() - start
                start = time.perf_counter()
                result = run_sweep(sweep, Path(tmp), pool)
                wall = time.perf_counter() - start
            run_walls = [float(r["wall_s"]) for r in read_table(Path(tmp)).ok()]
    if result.failed:
        raise SystemExit(f"{result.failed} runs failed")
    jobs = args.jobs
    single_rate = 1.0 / single
    sweep_rate = args.runs / wall
    cold_rate = args.runs / (wall + pool_start)
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} cores; {len(pids)} workers answered")
    print(f"single run: {args.duration:g} simulated s in {single:.3f} s ({args.duration / single:.1f}x real time)")
    print(f"a run's fixed cost (a {SHORT_S:g} s run: resolve, build, report): {fixed * 1e3:.0f} ms")
    print(f"pool start ({jobs} processes spawned, Phalanx imported): {pool_start:.2f} s, once per sweep")
    print(f"sweep on the warm pool: {args.runs} runs in {wall:.2f} s = {sweep_rate:.3f} runs/s")
    print(f"  ratio to {jobs} x the single-run rate: {sweep_rate / (jobs * single_rate):.2f} (target >= 0.8)")
    print(f"  per-run overhead: {(wall * jobs / args.runs - single) * 1e3:.0f} ms (target < 50 ms)")
    print(
        f"with the pool's start: ratio {cold_rate / (jobs * single_rate):.2f}, "
        f"per-run overhead {((wall + pool_start) * jobs / args.runs - single) * 1e3:.0f} ms"
    )
    mean_run = statistics.fmean(run_walls)
    print(
        f"a run in a worker took {mean_run:.3f} s on average, {mean_run / single:.2f} x the single run; "
        f"outside the runs (queueing, transfer, the table) {(wall * jobs / args.runs - mean_run) * 1e3:.0f} ms a run"
    )
    per_s = (single - fixed) / args.duration
    map_s = 300 * (fixed + 120 * per_s) / (jobs * min(1.0, sweep_rate / (jobs * single_rate))) + pool_start
    print(f"projected: a 10 x 10 map, 3 seeds of 120 s (300 runs) on {jobs} processes here: {map_s / 60:.1f} min")


if __name__ == "__main__":
    main()
