"""Every sample a lock-step run puts on the bus is pinned (sha256 of key and bytes, in order),
recorded before the world's ray casting and the simulator were reworked for large fleets: the
same seed must still give the same run, bit for bit, at 4 and 16 robots. World/meta (its
scenario text) is left out, and a telemetry's compute time (the host's CPU time for the tick)
is zeroed before hashing."""

from __future__ import annotations

import hashlib

import msgspec
import pytest

from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep
from phalanx.wire.codec import any_decoder, encode
from phalanx.wire.messages import Telemetry
from tests.world.scripted import fleet

PINNED = [
    (4, [], 10.0, "e4baa21977a6bc887a3b835c7ed2d394e6253cdab0322522d13c4866c16b10b6", 890),
    (16, [], 5.0, "9abfa570eeba6a7e3d08fd298e58da83ab880927e79531eeeb16ee00ed25449e", 1469),
    (4, ['sensor="ideal"'], 10.0, "83d84d0cf2e2bf630e828524d3fa86561908a3725fe78331650e1120539a7736", 890),
    (16, ['sensor="ideal"'], 5.0, "be99d7b858a583b892a8808a1eaf994d4832905416656e5a932928d8d9f63327", 1469),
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
        digest.update(key.encode() + b"\0" + payload)
        count += 1

    bus.subscribe("**", tap)
    run_lockstep(scn, duration_s, transport_for=lambda role, robot: bus)
    return digest.hexdigest(), count


@pytest.mark.parametrize(("robots", "overrides", "duration", "sha256", "samples"), PINNED)
def test_a_lockstep_run_is_bit_for_bit_the_pinned_one(robots, overrides, duration, sha256, samples):
    assert bus_digest(robots, overrides, duration) == (sha256, samples)
