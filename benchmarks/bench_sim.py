"""Real-time factor of ``phalanx sim`` on the paper's square, end to end and by part.

    python benchmarks/bench_sim.py [--duration 300] [--repeat 3]

For the LIDAR and the ideal sensor, best of N:

- end to end: ``phalanx sim examples/paper_static_calibrated.toml --duration D --no-figures``
  as a user runs it (a new process: start-up, the loops, the recording, the report);
  (on a machine with more than one core its recording is written by a process of its own,
  beside the loops: ``phalanx.sim.recorder``);
- start-up: ``phalanx --version`` (interpreter, imports, the command line);
- the loops alone (in this process, no recording);
- the recording inline (the same run writing its MCAP file in this process, minus the loops
  alone), and beside the loops: what it adds to the loops' process (queueing and pickling the
  samples) and what the recording process spends (its start-up, decoding, JSON, Foxglove, zstd);
- the report: computed from what the run recorded (as ``phalanx sim`` does), and reading the
  file back first (as ``phalanx report`` does).

Wall seconds and CPU seconds (user + system: less sensitive to a busy machine) are printed;
the real-time factor is simulated seconds per wall second. Targets (issue: one loop): end to
end at least 100x with the LIDAR and 400x with the ideal sensor.

    python benchmarks/bench_sim.py --agents 4 16 64 256 [--duration 10]

prints instead the simulator's speed as the fleet grows (the paper's square for 4, the lattice
``phalanx sim --agents N`` builds beyond): for each N and sensor, the set-up (building every
loop), and simulated seconds per CPU second of the loops alone and of the loops writing their
recording inline (everything on one core, as ``phalanx sim`` runs on a one-core machine).
Targets (issue: swarm size): at 256 robots, 2x with the LIDAR and 10x with the ideal sensor.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from phalanx.analysis.report import compute_report
from phalanx.build import build_lockstep
from phalanx.clock import SimTimebase
from phalanx.recording import read_recording
from phalanx.runtime.launcher import resolve_fleet
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_static_calibrated.toml"


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def best_process(argv: list[str], repeat: int, cwd: str) -> tuple[float, float]:
    """Best wall and CPU seconds of running ``argv`` as a new process."""
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        c0, t0 = _cpu_children(), time.perf_counter()
        subprocess.run(argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, _cpu_children() - c0)
    return wall, cpu


def best_call(fn, repeat: int) -> tuple[float, float]:
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        c0, t0 = _cpu_self(), time.perf_counter()
        fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, _cpu_self() - c0)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (the best is printed)")
    ap.add_argument("--agents", type=int, nargs="+", help="fleet sizes: print the speed as the fleet grows instead")
    args = ap.parse_args()
    if args.agents:
        swarm(args.agents, 10.0 if args.duration == 300.0 else args.duration)
        return
    d = args.duration
    print(f"phalanx sim, paper square (4 robots), {d:g} simulated s, best of {args.repeat}; wall s / cpu s")
    with tempfile.TemporaryDirectory() as tmp:
        start = best_process([sys.executable, "-m", "phalanx", "--version"], args.repeat, tmp)
        print(f"  start-up (phalanx --version): {start[0]:6.2f} / {start[1]:6.2f}")
        for sensor in ("lidar", "ideal"):
            argv = [
                sys.executable,
                "-m",
                "phalanx",
                "sim",
                str(EXAMPLE),
                "--duration",
                str(d),
                "--no-figures",
                "--sensor",
                sensor,
                "--out",
                str(Path(tmp) / "e2e.mcap"),
            ]
            e2e = best_process(argv, args.repeat, tmp)
            scn = load_scenario(EXAMPLE, [f'sensor="{sensor}"'])
            loops = best_call(lambda scn=scn: run_lockstep(scn, d), args.repeat)
            out = Path(tmp) / f"{sensor}.mcap"
            inline = best_call(lambda scn=scn, out=out: run_lockstep(scn, d, out), args.repeat)
            beside, child = best_beside(scn, d, out, args.repeat)
            recorded = run_lockstep(scn, d, out).recorded
            report = best_call(lambda rec=recorded: compute_report(rec), args.repeat)
            reread = best_call(lambda out=out: compute_report(read_recording(out)), args.repeat)
            print(
                f"  {sensor:5s}: end to end {e2e[0]:6.2f} / {e2e[1]:6.2f}  (real-time factor {d / e2e[0]:6.1f}; "
                f"{d / e2e[1]:6.1f} per cpu s)"
            )
            print(f"         loops alone {loops[0]:6.2f} / {loops[1]:6.2f} (factor {d / loops[0]:6.1f})")
            print(
                f"         recording inline +{inline[0] - loops[0]:5.2f} / +{inline[1] - loops[1]:5.2f}; "
                f"beside: loops +{beside[0] - loops[0]:5.2f} / +{beside[1] - loops[1]:5.2f}, "
                f"its process {child:5.2f} cpu s"
            )
            print(f"         report {report[0]:5.2f} / {report[1]:5.2f}, reading the file first {reread[0]:5.2f}")


def swarm(agents: list[int], d: float) -> None:
    """The simulator's speed at each fleet size, with the LIDAR and the ideal sensor."""
    print(f"phalanx sim at fleet sizes {agents}, {d:g} simulated s; speed = simulated s per cpu s (one core)")
    print("| N | sensor | set-up | loops alone | with the recording inline | recording's share |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in agents:
            for sensor in ("lidar", "ideal"):
                scn = resolve_fleet(EXAMPLE, [f'sensor="{sensor}"'], n)[1]
                bus = InMemoryBus()
                setup = best_call(lambda scn=scn, bus=bus: build_lockstep(scn, SimTimebase(), lambda r, k: bus), 1)
                loops = best_call(lambda scn=scn: run_lockstep(scn, d), 1)
                out = Path(tmp) / "run.mcap"
                inline = best_call(lambda scn=scn, out=out: run_lockstep(scn, d, out), 1)
                share = (inline[1] - loops[1]) / inline[1]
                print(
                    f"| {n} | {sensor} | {setup[1]:.2f} s | {d / (loops[1] - setup[1]):.1f}x | "
                    f"{d / (inline[1] - setup[1]):.1f}x | {100 * share:.0f} % |",
                    flush=True,
                )


def best_beside(scn, d: float, out: Path, repeat: int) -> tuple[tuple[float, float], float]:
    """Best wall and CPU seconds of the loops' process with the recording process beside it,
    and the least CPU seconds that process spent."""
    wall, cpu, child = float("inf"), float("inf"), float("inf")
    for _ in range(repeat):
        k0, c0, t0 = _cpu_children(), _cpu_self(), time.perf_counter()
        run_lockstep(scn, d, out, recorder_process=True)
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, _cpu_self() - c0)
        child = min(child, _cpu_children() - k0)
    return (wall, cpu), child


if __name__ == "__main__":
    main()
