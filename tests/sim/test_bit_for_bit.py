"""Every sample a lock-step run puts on the bus is pinned (sha256 of key and bytes, in order),
recorded before the world's ray casting and the simulator were reworked for large fleets: the
same seed must still give the same run, bit for bit, at 4 and 16 robots. World/meta (its
scenario text) is left out, a telemetry's compute time (the host's CPU time for the tick) is
zeroed and the fleet shape's source (the scenario file's path on this host) is blanked before
hashing, so the digest is the same in any checkout."""

from __future__ import annotations

import hashlib

import msgspec
import pytest

from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep
from phalanx.wire.codec import any_decoder, encode
from phalanx.wire.messages import FleetShape, Telemetry
from tests.world.scripted import fleet

PINNED = [
    (4, [], 10.0, "a28acf5c143e9d57f9e1e0e865317beb573fda48538950e24549fe86bd51297b", 890),
    (16, [], 5.0, "533c2f9bdda66e168d5a4b91463e10e120e7a213031787b9c395f1370006abb6", 1469),
    (4, ['sensor="ideal"'], 10.0, "e0ce41eab6cf2585d3cbd2958a6b3404fb9dcc4f41d5d8af4d796e7b76df016a", 890),
    (16, ['sensor="ideal"'], 5.0, "0220a0a4dcb7a400d8cb1633ea835151d85c6468e5d57878baab74f35e314a00", 1469),
]


def bus_digest(robots: int, overrides: list[str], duration_s: float) -> tuple[str, int]:
    scn = fleet(robots, overrides)
    decoder = any_decoder(scn.fleet)
    digest = hashlib.sha256()
    count = 0
    bus = InMemoryBus()

    def tap(key: str, payload: bytes) -> None:
        nonlocal count
        if key.endswith("world/meta"):
            return
        msg = decoder.decode(key, payload)
        if isinstance(msg, Telemetry):
            payload = encode(msgspec.structs.replace(msg, compute_time=0.0))
        elif isinstance(msg, FleetShape):
            payload = encode(msgspec.structs.replace(msg, source=""))
        digest.update(key.encode() + b"\0" + payload)
        count += 1

    bus.subscribe("**", tap)
    run_lockstep(scn, duration_s, transport_for=lambda role, robot: bus)
    return digest.hexdigest(), count


@pytest.mark.parametrize(("robots", "overrides", "duration", "sha256", "samples"), PINNED)
def test_a_lockstep_run_is_bit_for_bit_the_pinned_one(robots, overrides, duration, sha256, samples):
    assert bus_digest(robots, overrides, duration) == (sha256, samples)
