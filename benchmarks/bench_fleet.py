"""Benchmark (not a test): whole fleets as separate processes, N = 4, 16, 64, 128, 256 agents.

    .venv/bin/python benchmarks/bench_fleet.py [--agents 4 16 64 128 256] [--duration 20] [--no-fork-agents]

For each N it starts the router, recorder, world, operator keeper and N agents (the paper's
square for 4, the rigid lattice beyond), lets the fleet run, and prints:

- the fraction of agent ticks not late (started within 20 ms of their schedule, from each
  agent's stop line),
- scan-to-command latency p50/p99: from the recorder's receipt of scan (K, s) to its receipt of
  the command robot K computed from that scan (telemetry links the command's seq to scan s);
  the recorder hears the command on the same router hop as the world, so this is the time to an
  applied command, minus one hop,
- the latency the transport adds, p50/p99, from the transport trace the world and the agents
  write when asked (``PHALANX_TRACE_DIR``, phalanx/runtime/transport.py): scan put by the world
  to scan received by its agent, and command put by an agent to command received by the world
  (which latches it for its next physics step), CLOCK_MONOTONIC on both ends (one host),
- a bare Zenoh round trip through the same router during the same run (64 B, operator role),
- CPU [% of one core], memory (RSS, and PSS / USS: forked agents share their template's pages)
  and wake-ups per second (context switches of all its threads) per agent, of the world, and of
  a bare Zenoh client publishing at 5 Hz beside the fleet (benchmarks/bare_client.py), the
  yardstick: the ratio agent / bare client is printed,
- start-up: from the first process started until every agent and the world logged their start line.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from phalanx.runtime import session as runtime_session  # noqa: E402
from phalanx.runtime.launcher import Fleet, fleet_overrides  # noqa: E402
from phalanx.runtime.transport import TRACE_ENV  # noqa: E402
from phalanx.wire import keys  # noqa: E402

CLK_TCK = 100


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except FileNotFoundError:  # it died during the measurement
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:  # it died during the measurement
        pass
    return float("nan")


def pss_uss_mb(pid: int) -> tuple[float, float]:
    """Proportional and unique set size [MB] (pages shared with n processes count 1/n in PSS,
    not at all in USS), from /proc/PID/smaps_rollup."""
    kb: dict[str, int] = {}
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
            name, _, rest = line.partition(":")
            kb[name] = int(rest.split()[0])
    except OSError:  # it died during the measurement
        return float("nan"), float("nan")
    if "Pss" not in kb:  # a zombie: it died during the measurement
        return float("nan"), float("nan")
    return kb["Pss"] / 1024, (kb["Private_Clean"] + kb["Private_Dirty"]) / 1024


def context_switches(pid: int) -> int:
    """Voluntary and involuntary context switches of every thread of ``pid`` so far: one per
    wake-up, about."""
    total = 0
    tasks = Path(f"/proc/{pid}/task")
    if not tasks.exists():  # it died during the measurement
        return -1
    for task in tasks.iterdir():
        try:
            for line in (task / "status").read_text().splitlines():
                if line.endswith("ctxt_switches:") or "ctxt_switches:" in line:
                    total += int(line.split()[1])
        except FileNotFoundError:  # a thread that ended
            pass
    return total


def transport_latencies(trace_dir: Path) -> dict[str, list[float]]:
    """kind (``scan``, ``cmd``) -> the delays [s] from a put to its receipt, paired by key and
    the sender's sequence number across every process's trace file (module doc)."""
    puts: dict[tuple[str, str], float] = {}
    received: list[tuple[str, str, float]] = []
    for path in trace_dir.glob("*.trace"):
        for line in path.read_text().splitlines():
            what, key, sn, t = line.split()
            if what == "p":
                puts[(key, sn)] = float(t)
            else:
                received.append((key, sn, float(t)))
    out: dict[str, list[float]] = defaultdict(list)
    for key, sn, t in received:
        sent = puts.get((key, sn))
        if sent is not None:
            out[keys.parse(key)[1]].append(t - sent)
    return out


def round_trips(fleet: Fleet, count: int = 300) -> list[float]:
    """Ping-pong between two operator-role sessions through the fleet's router [s]."""
    f = fleet.scenario.fleet
    ping, pong = keys.op(f, 9001), keys.op(f, 9002)
    got = threading.Event()
    rtts = []
    with (
        runtime_session.open_client(fleet.creds("operator"), connect_timeout_ms=60000) as a,
        runtime_session.open_client(fleet.creds("operator"), connect_timeout_ms=60000) as b,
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


def wait_ready(fleet: Fleet, t_start: float, timeout_s: float) -> float:
    """Wait until the world and every agent have logged their start line; returns the seconds
    since ``t_start`` [s; monotonic]."""
    names = [n for n in fleet.children if n.startswith("agent-")] + ["world"]
    pending = set(names)
    while pending and time.monotonic() - t_start < timeout_s:
        for name in list(pending):
            if " started" in (fleet.logs / f"{name}.log").read_text():
                pending.discard(name)
        time.sleep(0.5)
    return time.monotonic() - t_start


def bench(n: int, duration: float, workdir: Path, sets: list[str] | None = None, fork_agents: bool = True) -> dict:
    overrides = fleet_overrides(None, list(sets or []), n)
    run_dir = workdir / f"n{n}-{time.strftime('%H%M%S')}"
    trace_dir = run_dir.with_name(run_dir.name + "-trace")
    os.environ[TRACE_ENV] = str(trace_dir)  # the world's and the agents' transport trace (children inherit it)
    fleet = Fleet(
        None,
        overrides,
        port=free_port(),
        run_dir=run_dir,
        include_scans=True,
        play_script=False,
        stop_timeout_s=10.0,
        fork_agents=fork_agents,
    )
    bare = None
    try:
        t_start = time.monotonic()
        fleet.start()
        del os.environ[TRACE_ENV]
        ready_s = wait_ready(fleet, t_start, timeout_s=240.0)
        bare = subprocess.Popen(
            [
                sys.executable,
                str(Path(__file__).with_name("bare_client.py")),
                fleet.creds("operator"),
                str(duration + 60),
            ],
            stdout=subprocess.DEVNULL,
        )
        time.sleep(3.0)  # the first scans and commands flow, the bare client is connected
        agents = {name: c.pid for name, c in fleet.children.items() if name.startswith("agent-") and c.alive()}
        world = fleet.children["world"].pid
        watched = [*agents.values(), world, bare.pid]
        cpu0 = {p: cpu_seconds(p) for p in watched}
        ctx0 = {p: context_switches(p) for p in watched}
        t0 = time.monotonic()
        try:
            rtts = round_trips(fleet)
        except zenoh.ZError as exc:  # a router too busy to let the operator in: the row goes on without
            print(f"round trip not measured: {exc}", file=sys.stderr)
            rtts = []
        remaining = duration - (time.monotonic() - t0)
        if remaining > 0:
            time.sleep(remaining)
        wall = time.monotonic() - t0
        cpu = {p: (cpu_seconds(p) - cpu0[p]) / wall * 100 for p in cpu0}
        wakeups = {p: (context_switches(p) - ctx0[p]) / wall for p in ctx0}
        died = [c.name for c in fleet.check()]
        agents = {n: p for n, p in agents.items() if fleet.children[n].alive()}  # the memory of the living
        rss = {p: rss_mb(p) for p in [*agents.values(), world, bare.pid]}
        pss_uss = {p: pss_uss_mb(p) for p in rss}
    finally:
        os.environ.pop(TRACE_ENV, None)
        if bare is not None:
            bare.kill()
            bare.wait(timeout=10)
        fleet.stop()
    ticks = late = 0
    for name in agents:
        m = re.search(r"stopped ticks=(\d+) late_ticks=(\d+)", (fleet.logs / f"{name}.log").read_text())
        if m:
            ticks += int(m.group(1))
            late += int(m.group(2))
    lat = latencies(fleet.record)
    hop = transport_latencies(trace_dir)
    agent_cpu = [cpu[p] for p in agents.values()]
    agent_rss = [rss[p] for p in agents.values()]

    def pct(xs: list[float], q: float) -> float:
        return float(np.percentile(xs, q) * 1e3) if xs else float("nan")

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
        "scan_transport_p50_ms": pct(hop["scan"], 50),
        "scan_transport_p99_ms": pct(hop["scan"], 99),
        "scans_traced": len(hop["scan"]),
        "cmd_transport_p50_ms": pct(hop["cmd"], 50),
        "cmd_transport_p99_ms": pct(hop["cmd"], 99),
        "cmds_traced": len(hop["cmd"]),
        "agent_cpu_pct": statistics.mean(agent_cpu),
        "agent_cpu_max_pct": max(agent_cpu),
        "agent_rss_mb": statistics.mean(agent_rss),
        "agent_pss_mb": statistics.mean(pss_uss[p][0] for p in agents.values()),
        "agent_uss_mb": statistics.mean(pss_uss[p][1] for p in agents.values()),
        "agent_wakeups_s": statistics.mean(wakeups[p] for p in agents.values()),
        "bare_cpu_pct": cpu[bare.pid],
        "bare_rss_mb": rss[bare.pid],
        "bare_wakeups_s": wakeups[bare.pid],
        "world_cpu_pct": cpu[world],
        "world_rss_mb": rss[world],
        "fork_agents": fleet.fork_agents,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    parser.add_argument("--duration", type=float, default=20.0, help="measured seconds per fleet")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/phalanx-bench"))
    parser.add_argument("--json", action="store_true", help="print one JSON object per N")
    parser.add_argument(
        "--no-fork-agents",
        dest="fork_agents",
        action="store_false",
        help="start every agent as its own interpreter instead of forking it from the template",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="scenario override for every fleet, e.g. --set agent.friction_compensation_m_s=0 (repeatable)",
    )
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    print(
        f"{'N':>4} {'not late':>8} {'scan->cmd p50/p99':>17} {'scan hop p50/p99':>16} {'cmd hop p50/p99':>15} "
        f"{'rtt p50/p99':>13} {'agent CPU':>9} {'bare':>5} {'ratio':>5} "
        f"{'agent RSS/PSS/USS':>17} {'bare RSS':>8} {'wakeups/s':>9} {'world CPU':>9} {'startup':>7} died"
    )
    print(
        f"{'':>4} {'':>8} {'[ms]':>17} {'[ms]':>16} {'[ms]':>15} {'[ms]':>13} {'[%]':>9} {'[%]':>5} {'':>5} "
        f"{'[MB]':>17} {'[MB]':>8} {'agent/bare':>9} {'[%]':>9} {'[s]':>7}"
    )
    for n in args.agents:
        r = bench(n, args.duration, args.workdir, args.sets, args.fork_agents)
        if args.json:
            print(json.dumps(r))
        print(
            f"{n:>4} {r['not_late'] * 100:7.1f}% {r['latency_p50_ms']:8.0f} / {r['latency_p99_ms']:<6.0f}"
            f"{r['scan_transport_p50_ms']:8.1f} / {r['scan_transport_p99_ms']:<5.1f}"
            f"{r['cmd_transport_p50_ms']:7.1f} / {r['cmd_transport_p99_ms']:<5.1f}"
            f"{r['rtt_p50_ms']:6.2f} / {r['rtt_p99_ms']:<5.1f}"
            f"{r['agent_cpu_pct']:9.2f} {r['bare_cpu_pct']:5.2f} {r['agent_cpu_pct'] / r['bare_cpu_pct']:5.1f} "
            f"{r['agent_rss_mb']:7.1f}/{r['agent_pss_mb']:4.1f}/{r['agent_uss_mb']:4.1f} {r['bare_rss_mb']:8.1f} "
            f"{r['agent_wakeups_s']:4.0f}/{r['bare_wakeups_s']:<4.0f} {r['world_cpu_pct']:9.1f} "
            f"{r['startup_s']:7.1f} {len(r['died'])}",
            flush=True,
        )
    print(f"load average after: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")


if __name__ == "__main__":
    main()
