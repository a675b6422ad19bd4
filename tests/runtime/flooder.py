"""A legitimate client that floods one key as fast as it can: ``python -m tests.runtime.flooder
CREDENTIALS KEY SECONDS``.

It logs in with the credentials of the key's rightful sender (``operator`` for ``op/2``,
``world`` for ``scan/2``, ``agent-2`` for ``cmd/2``) and puts well-formed messages of the key's
type with a declared publisher for ``SECONDS`` [s], then prints ``flooder sent=N rate=R``
(R in puts/s) and exits.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from phalanx.runtime import session as runtime_session
from phalanx.wire import codec, keys
from phalanx.wire.messages import OperatorCommand, Scan, Telemetry, VelocityCommand, pack_f32


def message_for(key: str, seq: int):
    """A well-formed message for per-robot ``key`` (its robot id matches the key)."""
    _, kind, robot = keys.parse(key)
    z = pack_f32(np.zeros(2))
    if kind == "op":
        return OperatorCommand(
            robot=robot, seq=seq, neighbors=[1, 3], sigma_translation=z, sigma_rotation=z, sigma_scaling=z
        )
    if kind == "scan":
        return Scan(
            robot=robot,
            seq=seq,
            stamp=0.0,
            angle_min=0.0,
            angle_increment=0.1,
            sweep_period=0.2,
            ranges=pack_f32(np.full(8, 1.25)),
        )
    if kind == "cmd":
        return VelocityCommand(robot=robot, seq=seq, stamp=1.0, vx=0.0, vy=0.0)
    return Telemetry(
        robot=robot,
        seq=seq,
        stamp=1.0,
        tick_period=0.2,
        compute_time=0.0,
        scan_seq=0,
        scan_age=0.0,
        neighbors=[1, 3],
        ranges=z,
        bearings=z,
        errors=z,
        muhat=z,
        estimates=[True, False],
        tracked=[True, True],
        scale=1.0,
        vx=0.0,
        vy=0.0,
    )


def main(credentials: str, key: str, seconds: float) -> None:
    payloads = [codec.encode(message_for(key, seq)) for seq in range(1, 257)]
    sent = 0
    with runtime_session.open_client(credentials) as session:
        pub = session.declare_publisher(key)
        time.sleep(0.3)
        start = time.monotonic()
        end = start + seconds
        while time.monotonic() < end:
            for p in payloads:
                pub.put(p)
            sent += len(payloads)
        elapsed = time.monotonic() - start
    print(f"flooder sent={sent} rate={sent / elapsed:.0f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
