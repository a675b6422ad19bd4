"""How long a legitimate login takes while idle TCP connections flood the router.

For each router configuration (Zenoh's defaults for the handshake, then Phalanx's: see
``ACCEPT_TIMEOUT_MS`` and ``ACCEPT_PENDING`` in phalanx/runtime/session.py) and each flood size,
starts a router process on loopback, floods it with ``N`` idle connections that are topped up
whenever the router closes one (tests/runtime/flood.py), and logs in as ``agent-1`` with the
agents' own client configuration (``connect_timeout_ms=10000``) ``--logins`` times in a row.
Prints, per case, how many logins succeeded, the median and worst time to an open session, and
the router's resident memory at the end of the logins.

    .venv/bin/python benchmarks/bench_router_flood.py [--floods 150,1000] [--logins 5] [--seconds 30]
        [--phalanx-only]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from phalanx.runtime import session as runtime_session

REPO = Path(__file__).resolve().parents[1]
ROUTER = (
    "import json, sys, time, resource, zenoh\n"
    "soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)\n"
    "resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))\n"
    "s = zenoh.open(zenoh.Config.from_json5(open(sys.argv[1]).read()))\n"
    "print('ready', flush=True)\n"
    "time.sleep(float(sys.argv[2]))\n"
    "s.close()\n"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def case(label: str, unicast: dict | None, flood_n: int, logins: int, seconds: float, tmp: Path) -> None:
    port = free_port()
    run = runtime_session.create_run_dir("bench", [1], f"tcp/127.0.0.1:{port}", path=tmp / f"{label}-{flood_n}")
    conf = runtime_session.router_config(run)
    if unicast is None:
        del conf["transport"]["unicast"]
    path = run.path / "router.json5"
    path.write_text(json.dumps(conf))
    router = subprocess.Popen(
        [sys.executable, "-c", ROUTER, str(path), str(seconds + 30)], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    flood = None
    try:
        assert router.stdout.readline().strip() == "ready"
        flood = subprocess.Popen(
            [sys.executable, "-m", "tests.runtime.flood", "127.0.0.1", str(port), str(flood_n), str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        assert flood.stdout.readline().startswith("flood ready")
        time.sleep(1.0)
        times, failed = [], 0
        conf_client = runtime_session.client_config(run, "agent-1", connect_timeout_ms=10000)
        for _ in range(logins):
            t0 = time.monotonic()
            try:
                with zenoh.open(conf_client):
                    times.append(time.monotonic() - t0)
            except zenoh.ZError:
                failed += 1
        ok = f"median {statistics.median(times):6.2f} s  worst {max(times):6.2f} s" if times else "no login succeeded"
        print(
            f"{label:18s} flood={flood_n:5d}  logins ok {len(times)}/{logins}  {ok:34s} router RSS "
            f"{rss_mb(router.pid):.0f} MB",
            flush=True,
        )
    finally:
        if flood is not None:
            flood.kill()
            flood.wait()
        router.kill()
        router.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--floods", default="150,1000", help="comma-separated flood sizes [connections]")
    ap.add_argument("--logins", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=40.0, help="how long each flood lasts at most [s]")
    ap.add_argument("--phalanx-only", action="store_true", help="skip Zenoh's defaults (each login fails after 10 s)")
    args = ap.parse_args()
    floods = [int(x) for x in args.floods.split(",")]
    phalanx = {
        "accept_timeout": runtime_session.ACCEPT_TIMEOUT_MS,
        "accept_pending": runtime_session.ACCEPT_PENDING,
        "max_sessions": runtime_session.MAX_SESSIONS,
        "max_links": 1,
    }
    with tempfile.TemporaryDirectory() as tmp:
        for n in floods:
            if not args.phalanx_only:
                case("zenoh defaults", None, n, args.logins, args.seconds, Path(tmp))
            case("phalanx router", phalanx, n, args.logins, args.seconds, Path(tmp))


if __name__ == "__main__":
    main()
