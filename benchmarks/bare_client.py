"""The yardstick of an agent's cost: a bare Zenoh client that publishes at 5 Hz and polls one
RingChannel subscriber, as an agent does, and nothing else (no numpy, no Phalanx).

    python benchmarks/bare_client.py CREDENTIALS_FILE DURATION_S

It logs in with a Phalanx credentials file (the operator's: it may put and subscribe ``op/*``)
and publishes 64 bytes on ``phalanx/<fleet>/op/9003`` every 0.2 s, subscribed to the same key.
``benchmarks/bench_fleet.py`` starts it beside each fleet and measures its CPU and memory as it
measures the agents'. Its 64 bytes are no Phalanx message: the fleet's recorder (which
subscribes ``op/*``) drops them as malformed and counts them, 5 a second, in its ``dropped``.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh


def main(credentials: str, duration_s: float) -> None:
    creds = json.loads(open(credentials).read())
    conf = {
        "mode": "client",
        "connect": {"endpoints": [creds["endpoint"]], "timeout_ms": 30000},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": creds["user"], "password": creds["password"]}}},
    }
    key = f"phalanx/{creds['fleet']}/op/9003"
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as session:
        sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        pub = session.declare_publisher(key)
        print("bare client started", flush=True)
        t_next = time.monotonic()
        end = t_next + duration_s
        payload = b"x" * 64
        while t_next < end:
            pub.put(payload)
            sub.try_recv()
            t_next += 0.2
            time.sleep(max(0.0, t_next - time.monotonic()))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
