"""Benchmark (not a test): a lattice fleet over three "hosts", its agents split over two site routers.

    sudo .venv/bin/python benchmarks/bench_multihost.py [--agents 128] [--duration 30]

Three network namespaces joined by veth pairs, made and removed here (as in
tests/runtime/test_multihost.py; root and iproute2 needed)::

    hub      10.78.1.1 ── 10.78.1.2   robots-a   site router, agents 1 .. N/2
    (hub router, world,
     recorder)
             10.78.2.1 ── 10.78.2.2   robots-b   site router, agents N/2+1 .. N

Every process is a client of the router on its own host's loopback; the site routers connect
to the hub as ``router-robots-a`` / ``router-robots-b`` and both ends' ACLs carry only the flows
of the agents behind that site (docs/DEPLOY.md). On each site host the agents are forked from
one template process started in that host's namespace (phalanx/runtime/template.py), 16 at a
time. Printed:

- start-up (until every agent logged its start line) and agents that died,
- agent ticks not late (from their stop lines) and scans each agent received per second,
- the transport-added latency of a scan (world on the hub to the agent on its site host, three
  router hops: hub, uplink, site) and of a command (back), p50 / p99, from the transport trace,
- the ACL's guarantees at this size, checked three ways: an *audit* of every key each agent
  received (its own ``scan/K`` and ``op/K`` only), a *denial probe* on each site host (a session
  with agent K's own credentials, before agent K starts, subscribes ``scan/*`` and another
  robot's ``scan/J``: no other robot's scan may arrive, while its own ``scan/K``, the positive
  control, does; ``scan/*`` delivers ``scan/K`` only), and the
  recorder on the hub hearing every robot's telemetry.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.bench_fleet import transport_latencies  # noqa: E402
from phalanx.runtime import session as runtime_session  # noqa: E402
from phalanx.runtime.launcher import AGENT_STARTED, START_WAVE  # noqa: E402
from phalanx.runtime.plan import write_agent_configs  # noqa: E402
from phalanx.runtime.supervisor import fleet_size_overrides  # noqa: E402
from phalanx.runtime.template import AgentTemplate, ForkedProcess  # noqa: E402
from phalanx.runtime.transport import TRACE_ENV  # noqa: E402
from phalanx.scenario.examples import find_scenario  # noqa: E402
from phalanx.scenario.load import write_resolved  # noqa: E402
from phalanx.wire import keys  # noqa: E402
from tests.runtime import netns  # noqa: E402
from tests.runtime.helpers import Process, child_env  # noqa: E402

ENDPOINT = "tcp/127.0.0.1:7447"  # every host's own loopback
HUB_ADDR = {"robots-a": "10.78.1.1", "robots-b": "10.78.2.1"}
SITE_ADDR = {"robots-a": "10.78.1.2", "robots-b": "10.78.2.2"}
START_TIMEOUT_S = 60.0


def phalanx(*args: str) -> list[str]:
    return [sys.executable, "-m", "phalanx", *args]


def probe(credentials: str, own: str, forbidden: list[str], wait_s: float) -> None:
    """``--probe``: subscribe ``own`` (the positive control) and each of ``forbidden`` with one
    agent's credentials; print one JSON line: per key expression subscribed, the keys of the
    samples it received and how many of each."""
    got: dict[str, Counter[str]] = {k: Counter() for k in [own, *forbidden]}
    with runtime_session.open_client(credentials, connect_timeout_ms=20000) as session:
        subs = [
            session.declare_subscriber(k, lambda s, k=k: got[k].update([str(s.key_expr)]))  # type: ignore[misc]
            for k in got
        ]
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and sum(got[own].values()) < 5:
            time.sleep(0.05)  # waiting for the positive control's samples
        time.sleep(1.0)  # as long again for anything the router might let through late
        for s in subs:
            s.undeclare()
    print(json.dumps({k: dict(c) for k, c in got.items()}))


def wait_started(procs: dict[str, ForkedProcess], logs: Path, timeout_s: float) -> list[str]:
    deadline = time.monotonic() + timeout_s
    pending = list(procs)
    while pending and time.monotonic() < deadline:
        pending = [
            n for n in pending if procs[n].poll() is None and AGENT_STARTED not in (logs / f"{n}.log").read_bytes()
        ]
        if pending:
            time.sleep(0.1)  # polling the agents' logs for their start line
    return pending


def bench(n: int, duration: float, workdir: Path) -> dict:  # noqa: C901 - the run's life in order
    overrides, scn = fleet_size_overrides(find_scenario(None), [], n)
    half = n // 2
    sites = {"robots-a": list(range(1, half + 1)), "robots-b": list(range(half + 1, n + 1))}
    root = workdir / f"multihost-n{n}-{time.strftime('%H%M%S')}"
    root.mkdir(parents=True)
    run = runtime_session.create_run_dir(
        scn.fleet, [r.id for r in scn.robots], ENDPOINT, path=root / "run", sites=sites
    )
    configs = write_agent_configs(scn, run.path)
    resolved = write_resolved(scn, run.path / "scenario.resolved.json")
    creds = lambda user: str(run.credentials_file(user))  # noqa: E731
    logs, trace = root / "logs", root / "trace"
    logs.mkdir()
    os.environ[TRACE_ENV] = str(trace)
    agents: dict[str, ForkedProcess] = {}
    templates: list[AgentTemplate] = []
    hub_procs: dict[str, Process] = {}
    probes: dict[str, dict] = {}
    with netns.Hosts("phxb") as hosts:
        hosts.add("hub")
        for site in sites:
            hosts.add(site)
            hosts.link("hub", site, HUB_ADDR[site], SITE_ADDR[site])

        def start(host: str, name: str, argv: list[str], ready: str | None = None) -> Process:
            p = hosts.spawn(host, argv, logs / f"{name}.log")
            if ready and not p.wait_for_log(ready, START_TIMEOUT_S):
                raise SystemExit(f"{name} did not start:\n{p.log_text()[-2000:]}")
            return p

        try:
            t0 = time.monotonic()
            listen = [x for s in sites for x in ("--listen", f"tcp/{HUB_ADDR[s]}:7447")]
            hub_procs["router"] = start(
                "hub",
                "router-hub",
                phalanx("router", "--run-dir", str(run.path), "--listen", ENDPOINT, *listen),
                "router listening on",
            )
            for site in sites:
                start(
                    site,
                    f"router-{site}",
                    phalanx(
                        "router",
                        "--run-dir",
                        str(run.path),
                        "--site",
                        site,
                        "--connect",
                        f"tcp/{HUB_ADDR[site]}:7447",
                        "--uplink-interface",
                        hosts.iface(site, "hub"),
                        "--listen",
                        ENDPOINT,
                    ),
                    "router listening on",
                )
            hub_procs["recorder"] = start(
                "hub",
                "recorder",
                phalanx("record", "--out", str(root / "run.mcap"), "--credentials", creds("recorder"), "--no-scans"),
            )
            hub_procs["world"] = start(
                "hub", "world", phalanx("world", str(resolved), "--credentials", creds("world")), " started"
            )
            for site, robots in sites.items():  # the denial probe, as the site's last agent, before it starts
                k, j = robots[-1], robots[0]
                out = hosts.run(
                    site,
                    [
                        sys.executable,
                        __file__,
                        "--probe",
                        creds(f"agent-{k}"),
                        keys.scan(scn.fleet, k),
                        keys.scan(scn.fleet, "*"),
                        keys.scan(scn.fleet, j),
                    ],
                    timeout_s=60.0,
                )
                probes[site] = json.loads(out.strip().splitlines()[-1])
            for site, robots in sites.items():
                command = ["ip", "netns", "exec", hosts.namespaces[site], sys.executable, "-m", "phalanx"]
                template = AgentTemplate(command, logs / f"template-{site}.log", child_env())
                templates.append(template)
                for i in range(0, len(robots), START_WAVE):
                    wave = {}
                    for r in robots[i : i + START_WAVE]:
                        name = f"agent-{r}"
                        argv = ["agent", "--config", str(configs[r]), "--credentials", creds(name)]
                        open(logs / f"{name}.log", "ab").close()
                        wave[name] = agents[name] = template.fork(argv, logs / f"{name}.log")
                    wait_started(wave, logs, START_TIMEOUT_S)
            late = wait_started(agents, logs, START_TIMEOUT_S)
            ready_s = time.monotonic() - t0
            time.sleep(duration)  # the measured run
            died = sorted(n for n, p in agents.items() if p.poll() is not None)
            for p in agents.values():
                p.send_signal(2)
            for p in agents.values():
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.send_signal(9)
                    p.wait(timeout=10)
            for name in ("world", "recorder"):
                hub_procs[name].stop()
        finally:
            for p in agents.values():
                if p.poll() is None:
                    p.send_signal(9)
                    p.wait(timeout=10)
            for t in templates:
                t.close()
            os.environ.pop(TRACE_ENV, None)
    ticks = late_ticks = scans = 0
    for name in agents:
        m = re.search(
            r"stopped ticks=(\d+) late_ticks=(\d+) max_late_ms=\S+ scans=(\d+)", (logs / f"{name}.log").read_text()
        )
        if m:
            ticks, late_ticks, scans = ticks + int(m[1]), late_ticks + int(m[2]), scans + int(m[3])
    # the audit: every key each agent's transport received
    strays = []
    for path in trace.glob("agent-*.trace"):
        robot = int(path.name.split(".")[0].removeprefix("agent-"))
        allowed = {keys.scan(scn.fleet, robot), keys.op(scn.fleet, robot)}
        strays += [
            line.split()[1]
            for line in path.read_text().splitlines()
            if line[0] == "r" and line.split()[1] not in allowed
        ]
    from phalanx.recording import read_recording  # the recording, once the run is over

    rec = read_recording(root / "run.mcap")
    hop = transport_latencies(trace)

    def pct(xs: list[float], q: float) -> float:
        return float(np.percentile(xs, q) * 1e3) if xs else float("nan")

    return {
        "agents": n,
        "sites": {s: len(r) for s, r in sites.items()},
        "startup_s": ready_s,
        "not_started": late,
        "died": died,
        "not_late": (ticks - late_ticks) / ticks if ticks else float("nan"),
        "scans_per_agent_s": scans / n / duration,
        "scan_hop_p50_ms": pct(hop["scan"], 50),
        "scan_hop_p99_ms": pct(hop["scan"], 99),
        "cmd_hop_p50_ms": pct(hop["cmd"], 50),
        "cmd_hop_p99_ms": pct(hop["cmd"], 99),
        "audit_stray_keys": len(strays),
        "probes": probes,
        "telemetry_robots_recorded": len(rec.telemetry),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, default=128)
    parser.add_argument("--duration", type=float, default=30.0, help="measured seconds")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "phalanx-bench")
    parser.add_argument("--probe", nargs="+", help=argparse.SUPPRESS)  # CREDENTIALS OWN FORBIDDEN...
    args = parser.parse_args()
    if args.probe:
        probe(args.probe[0], args.probe[1], args.probe[2:], 20.0)
        return
    reason = netns.unavailable()
    if reason:
        print(f"error: several hosts need network namespaces: {reason}", file=sys.stderr)
        raise SystemExit(2)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    r = bench(args.agents, args.duration, args.workdir)
    print(json.dumps(r))
    own_ok = all(sum(list(p.values())[0].values()) > 0 for p in r["probes"].values())
    own_keys = [list(p)[0] for p in r["probes"].values()]
    denied = all(
        set(got) <= {own} for own, p in zip(own_keys, r["probes"].values()) for got in list(p.values())[1:]
    )  # scan/* may deliver the agent's own scan/K, never another's
    print(
        f"agents {r['agents']} over {r['sites']}: started in {r['startup_s']:.1f} s, died {len(r['died'])}, "
        f"ticks not late {r['not_late'] * 100:.1f} %, scans {r['scans_per_agent_s']:.2f}/s per agent\n"
        f"transport-added, three router hops: scan p50 / p99 {r['scan_hop_p50_ms']:.1f} / {r['scan_hop_p99_ms']:.1f} ms, "
        f"command {r['cmd_hop_p50_ms']:.1f} / {r['cmd_hop_p99_ms']:.1f} ms\n"
        f"ACL: audit {r['audit_stray_keys']} keys beyond each agent's own; probe own scan received "
        f"{'yes' if own_ok else 'NO'}, another robot's scan through scan/* or its own key "
        f"{'denied' if denied else 'LEAKED'}; "
        f"telemetry of {r['telemetry_robots_recorded']} / {r['agents']} robots recorded on the hub"
    )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
