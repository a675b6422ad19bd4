"""The cockpit's cost for a 16-robot fleet: one frame's computation and size, and frames pushed.

Feeds a :class:`phalanx.view.live.LiveView` with a 16-robot lattice's truth at 20 Hz and every
robot's telemetry at 5 Hz (plus scans with --scans), serves it with the real
:class:`phalanx.view.server.ViewServer`, and reads the event stream with N clients.

    .venv/bin/python benchmarks/bench_view.py [--robots 16] [--clients 2] [--seconds 5] [--scans]
        [--attempts 300]

``--attempts N``: while the clients read, N more connections each ask for ``/events`` at once
and hold what they get open (a stream flood); it prints how many were served and refused.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time
import urllib.request

import numpy as np

from phalanx.runtime.launcher import fleet_overrides
from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import scenario_to_json
from phalanx.view.live import LiveView
from phalanx.view.server import ViewServer
from phalanx.wire.messages import Scan, Telemetry, Truth, WorldMeta, pack_f32


def main() -> None:  # noqa: C901 - a benchmark's measurements in the order it prints them
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--clients", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--scans", action="store_true")
    ap.add_argument("--attempts", type=int, default=0, help="event streams attempted at once during the run")
    a = ap.parse_args()
    s = load_scenario(default_scenario_path(), fleet_overrides(None, [], a.robots))
    live = LiveView(None)
    live.receive(WorldMeta(fleet=s.fleet, stamp=0.0, sensor=s.sensor, scenario_json=scenario_to_json(s)))
    rng = np.random.default_rng(0)
    pos = s.shape_positions()
    stop = threading.Event()

    def feed():
        k = 0
        while not stop.is_set():
            k += 1
            p = pos + rng.normal(scale=0.01, size=pos.shape)
            live.receive(
                Truth(
                    stamp=k / 20,
                    positions=pack_f32(p.ravel()),
                    headings=pack_f32(np.zeros(s.n)),
                    velocities=pack_f32(np.zeros(2 * s.n)),
                )
            )
            if k % 4 == 0:
                for r in s.robots:
                    z = pack_f32(np.zeros(len(r.neighbors)))
                    live.receive(
                        Telemetry(
                            robot=r.id,
                            seq=k,
                            stamp=k / 20,
                            tick_period=0.2,
                            compute_time=0.001,
                            scan_seq=k,
                            scan_age=0.01,
                            neighbors=r.neighbors,
                            ranges=z,
                            bearings=z,
                            errors=z,
                            muhat=z,
                            estimates=[True] * len(r.neighbors),
                            tracked=[True] * len(r.neighbors),
                            scale=1.0,
                            vx=0.0,
                            vy=0.0,
                        )
                    )
                    if a.scans:
                        live.receive(
                            Scan(
                                robot=r.id,
                                seq=k,
                                stamp=k / 20,
                                angle_min=0.0,
                                angle_increment=2 * np.pi / 360,
                                sweep_period=0.2,
                                ranges=pack_f32(rng.uniform(0.2, 5.0, 360)),
                            )
                        )
            stop.wait(0.05)

    threading.Thread(target=feed, daemon=True).start()
    time.sleep(0.5)
    t0 = time.perf_counter()
    n = 200
    for _ in range(n):
        f = live.frame()
    per_frame_ms = (time.perf_counter() - t0) / n * 1e3
    import json

    size = len(json.dumps(f))
    counts = [0] * a.clients
    with ViewServer(live, "127.0.0.1", 0, rate_hz=a.rate) as srv:

        def client(i):
            with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/events", timeout=5) as r:
                end = time.monotonic() + a.seconds
                buf = b""
                while time.monotonic() < end:
                    buf += r.read1(1 << 16)
                    counts[i] += buf.count(b"event: frame")
                    buf = buf[buf.rfind(b"\n\n") + 2 :] if b"\n\n" in buf else buf

        def attempt() -> socket.socket:
            sock = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
            sock.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n\r\n".encode())
            return sock

        threads = [threading.Thread(target=client, args=(i,)) for i in range(a.clients)]
        for t in threads:
            t.start()
        flood = [attempt() for _ in range(a.attempts)]
        answers = [sock.recv(12)[9:12] for sock in flood]
        for t in threads:
            t.join()
        for sock in flood:
            sock.close()
    stop.set()
    print(f"robots={s.n} edges={len(s.edges)} scans={a.scans}")
    print(f"frame(): {per_frame_ms:.2f} ms per frame, {size / 1024:.1f} KiB JSON")
    print(
        f"pushed at {a.rate:g} Hz to {a.clients} clients for {a.seconds:g} s: "
        + ", ".join(f"{c / a.seconds:.1f} frames/s" for c in counts)
    )
    if a.attempts:
        print(
            f"under {a.attempts} attempted streams: {answers.count(b'200')} served, "
            f"{answers.count(b'503')} refused (cap {srv.max_streams})"
        )


if __name__ == "__main__":
    main()
