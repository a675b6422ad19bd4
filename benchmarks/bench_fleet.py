"""Benchmark (not a test): whole fleets as separate processes, N = 4, 16, 64 agents.

    .venv/bin/python benchmarks/bench_fleet.py [--agents 4 16 64] [--duration 20]

For each N it starts the router, recorder, world, operator keeper and N agents (the paper's
square for 4, the rigid lattice beyond), lets the fleet run, and prints:

- the fraction of agent ticks not late (started within 20 ms of their schedule, from each
  agent's stop line),
- scan-to-command latency p50/p99: from the recorder's receipt of scan (K, s) to its receipt of
  the command robot K computed from that scan (telemetry links the command's seq to scan s);
  the recorder hears the command on the same router hop as the world, so this is the time to an
  applied command, minus one hop,
- a bare Zenoh round trip through the same router during the same run (64 B, operator role),
- CPU [% of one core] and memory (RSS) per agent, and of the world, from /proc.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from phalanx.runtime import session as runtime_session  # noqa: E402
from phalanx.runtime.launcher import Fleet, fleet_overrides  # noqa: E402
from phalanx.wire import keys  # noqa: E402

CLK_TCK = 100


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def round_trips(fleet: Fleet, count: int = 300) -> list[float]:
    """Ping-pong between two operator-role sessions through the fleet's router [s]."""
    f = fleet.scenario.fleet
    ping, pong = keys.op(f, 9001), keys.op(f, 9002)
    got = threading.Event()
    rtts = []
    with (
        runtime_session.open_client(fleet.creds("operator")) as a,
        runtime_session.open_client(fleet.creds("operator")) as b,
    ):
        pub_b = b.declare_publisher(pong, express=True)
        sub_b = b.declare_subscriber(ping, lambda s: pub_b.put(s.payload.to_bytes()))
        sub_a = a.declare_subscriber(pong, lambda s: got.set())
        pub_a = a.declare_publisher(ping, express=True)
        time.sleep(0.5)
        payload = b"x" * 64
        for _ in range(count):
            got.clear()
            t0 = time.perf_counter()
            pub_a.put(payload)
            if got.wait(1.0):
                rtts.append(time.perf_counter() - t0)
            time.sleep(0.005)
        sub_a.undeclare(), sub_b.undeclare()
    return rtts


def latencies(recording_path: Path) -> list[float]:
    from phalanx.recording import read_recording

    rec = read_recording(recording_path, include_scans=True)
    out = []
    for r, tel in rec.telemetry.items():
        scans = {int(m.seq): t for t, m in rec.scans.get(r, [])}
        cmds = rec.commands.get(r)
        if cmds is None:
            continue
        cmd_t = dict(zip(cmds.seq.astype(int), cmds.t))
        for seq, scan_seq in zip(tel.seq.astype(int), tel.scan_seq.astype(int)):
            if scan_seq in scans and seq in cmd_t:
                out.append(cmd_t[seq] - scans[scan_seq])
    return out


def wait_ready(fleet: Fleet, timeout_s: float) -> float:
    """Wait until the world and every agent have logged their start line; returns the seconds."""
    t0 = time.monotonic()
    names = [n for n in fleet.children if n.startswith("agent-")] + ["world"]
    pending = set(names)
    while pending and time.monotonic() - t0 < timeout_s:
        for name in list(pending):
            if " started" in (fleet.logs / f"{name}.log").read_text():
                pending.discard(name)
        time.sleep(0.5)
    time.sleep(3.0)  # the first scans and commands flow
    return time.monotonic() - t0


def bench(n: int, duration: float, workdir: Path, sets: list[str] | None = None) -> dict:
    overrides = fleet_overrides(None, list(sets or []), n)
    fleet = Fleet(
        None,
        overrides,
        port=free_port(),
        run_dir=workdir / f"n{n}-{time.strftime('%H%M%S')}",
        include_scans=True,
        play_script=False,
        stop_timeout_s=10.0,
    )
    try:
        fleet.start()
        ready_s = wait_ready(fleet, timeout_s=240.0)
        agents = {name: c.pid for name, c in fleet.children.items() if name.startswith("agent-")}
        world = fleet.children["world"].pid
        cpu0 = {p: cpu_seconds(p) for p in [*agents.values(), world]}
        t0 = time.monotonic()
        rtts = round_trips(fleet)
        remaining = duration - (time.monotonic() - t0)
        if remaining > 0:
            time.sleep(remaining)
        wall = time.monotonic() - t0
        cpu = {p: (cpu_seconds(p) - cpu0[p]) / wall * 100 for p in cpu0}
        rss = {p: rss_mb(p) for p in cpu0}
        died = [c.name for c in fleet.check()]
    finally:
        fleet.stop()
    ticks = late = 0
    for name in agents:
        m = re.search(r"stopped ticks=(\d+) late_ticks=(\d+)", (fleet.logs / f"{name}.log").read_text())
        if m:
            ticks += int(m.group(1))
            late += int(m.group(2))
    lat = latencies(fleet.record)
    agent_cpu = [cpu[p] for p in agents.values()]
    agent_rss = [rss[p] for p in agents.values()]
    return {
        "agents": n,
        "startup_s": ready_s,
        "died": died,
        "ticks": ticks,
        "not_late": (ticks - late) / ticks if ticks else float("nan"),
        "latency_p50_ms": float(np.percentile(lat, 50) * 1e3) if lat else float("nan"),
        "latency_p99_ms": float(np.percentile(lat, 99) * 1e3) if lat else float("nan"),
        "rtt_p50_ms": statistics.median(rtts) * 1e3 if rtts else float("nan"),
        "rtt_p99_ms": float(np.percentile(rtts, 99) * 1e3) if rtts else float("nan"),
        "agent_cpu_pct": statistics.mean(agent_cpu),
        "agent_rss_mb": statistics.mean(agent_rss),
        "world_cpu_pct": cpu[world],
        "world_rss_mb": rss[world],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    parser.add_argument("--duration", type=float, default=20.0, help="measured seconds per fleet")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/phalanx-bench"))
    parser.add_argument("--json", action="store_true", help="print one JSON object per N")
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="scenario override for every fleet, e.g. --set agent.friction_compensation_m_s=0 (repeatable)",
    )
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    print(
        f"{'N':>4} {'not late':>8} {'scan->cmd p50/p99 [ms]':>23} {'rtt p50/p99 [ms]':>17} "
        f"{'agent CPU [%]':>13} {'agent RSS [MB]':>14} {'world CPU [%]':>13} {'startup [s]':>11} died"
    )
    for n in args.agents:
        r = bench(n, args.duration, args.workdir, args.sets)
        if args.json:
            print(json.dumps(r))
        print(
            f"{n:>4} {r['not_late'] * 100:7.1f}% {r['latency_p50_ms']:11.1f} / {r['latency_p99_ms']:<9.1f}"
            f"{r['rtt_p50_ms']:8.2f} / {r['rtt_p99_ms']:<7.2f} {r['agent_cpu_pct']:13.1f} {r['agent_rss_mb']:14.1f} "
            f"{r['world_cpu_pct']:13.1f} {r['startup_s']:11.1f} {len(r['died'])}",
            flush=True,
        )


if __name__ == "__main__":
    main()
