"""Round trip client -> router -> client -> router -> client through a router with the fleet's ACL.

Starts a router (``phalanx router``) and a pong process as separate OS
processes on 127.0.0.1. The ping side is agent 1: it puts on ``cmd/1``; the pong side is the
world: it receives ``cmd/*`` and puts the same payload back on ``scan/1``, which only agent 1
may receive. One message in flight at a time; prints median and p99 per payload size.

    .venv/bin/python benchmarks/bench_zenoh_roundtrip.py [--count 2000] [--sizes 64 1500]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from phalanx.runtime import session as runtime_session
from phalanx.wire import keys

REPO = Path(__file__).resolve().parents[1]
FLEET = "bench"
REPLY_TIMEOUT_S = 1.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pong(credentials: Path, duration_s: float) -> None:
    """The world side: echo every ``cmd/1`` payload on ``scan/1`` until SIGTERM or ``duration_s``."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with runtime_session.open_client(credentials) as session:
        pub = session.declare_publisher(keys.scan(FLEET, 1))
        sub = session.declare_subscriber(keys.cmd(FLEET, "*"), lambda s: pub.put(s.payload))
        print("pong ready", flush=True)
        stop.wait(duration_s)
        sub.undeclare()


def ping(credentials: Path, sizes: list[int], count: int, warmup: int) -> dict[int, np.ndarray]:
    """The agent side: ``count`` timed round trips per payload size [s]; lost replies are skipped."""
    results: dict[int, np.ndarray] = {}
    reply = threading.Event()
    expected = [-1]

    def on_reply(sample) -> None:
        if struct.unpack_from("<q", sample.payload.to_bytes())[0] == expected[0]:
            reply.set()

    with runtime_session.open_client(credentials) as session:
        session.declare_subscriber(keys.scan(FLEET, 1), on_reply)
        pub = session.declare_publisher(keys.cmd(FLEET, 1))
        time.sleep(0.5)
        seq = 0
        for size in sizes:
            pad = b"\x00" * (size - 8)
            times = []
            for i in range(warmup + count):
                seq += 1
                expected[0] = seq
                reply.clear()
                t0 = time.perf_counter()
                pub.put(struct.pack("<q", seq) + pad)
                if reply.wait(REPLY_TIMEOUT_S) and i >= warmup:
                    times.append(time.perf_counter() - t0)
            results[size] = np.array(times)
    return results


def main(count: int, sizes: list[int], warmup: int) -> None:
    """Start router and pong, run ping, print the numbers, stop everything."""
    base = Path(tempfile.mkdtemp(prefix="phalanx-bench-"))
    run = runtime_session.create_run_dir(FLEET, [1, 2, 3, 4], f"tcp/127.0.0.1:{_free_port()}", path=base / "run")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    router = subprocess.Popen(
        [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    procs = [router]
    try:
        for line in router.stderr:
            if "router listening on" in line:
                break
        server = subprocess.Popen(
            [sys.executable, __file__, "--pong", str(run.credentials_file("world"))],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        procs.append(server)
        if server.stdout.readline().strip() != "pong ready":
            raise RuntimeError("pong process did not start")
        results = ping(run.credentials_file("agent-1"), sizes, count, warmup)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    print(f"zenoh round trip agent-1 -> router -> world -> router -> agent-1 (ACL on), {count} round trips")
    for size, t in results.items():
        ms = t * 1e3
        print(
            f"  payload {size:5d} B: median {np.median(ms):.3f} ms  p99 {np.percentile(ms, 99):.3f} ms  "
            f"min {ms.min():.3f} ms  lost {count - len(t)}"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--count", type=int, default=2000, help="timed round trips per payload size")
    parser.add_argument("--warmup", type=int, default=200, help="untimed round trips first")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 1500], help="payload sizes [bytes], >= 8")
    parser.add_argument("--pong", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--pong-duration", type=float, default=600.0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong is not None:
        pong(args.pong, args.pong_duration)
    else:
        if min(args.sizes) < 8:
            parser.error("payload sizes must be at least 8 bytes (the sequence number)")
        main(args.count, args.sizes, args.warmup)
