"""The bytes the world publishes are pinned: sha256 of every scan of a fixed seed, recorded before
the ray casting learned to cull bodies beyond the LIDAR's range (the culled world must publish
the same bits as the one that cast every beam against every body)."""

from __future__ import annotations

import pytest

from tests.world.scripted import fleet, published_digest

PINNED = [
    # robots, overrides, simulated s, sha256 of the scan samples, scans
    (4, [], 10.0, "0d86932a8f01db129d4c91464c425ca331c450730cffc9af320e4db09452221e", 196),
    (16, [], 10.0, "9daee6e7e8602f833379aaf9b526b0bd21a52c1236bc459d7505ddfd8b7e76d5", 784),
    (4, ['sensor="ideal"'], 10.0, "7ab3a6c957f66688041d1ec92cd3a15604a9118bd215590f8d5a9f4a2e81d80d", 196),
    (16, ['sensor="ideal"'], 10.0, "60800e3f63ed5b96ee282577f400dce2d84d27772690ba103984f5235aa472b7", 784),
    (16, ['world.base="deadzone"'], 10.0, "97d8979cb742cd0d105e22ca29cdfe5daa90f738d2824c3d1e006162e8f069b7", 784),
    # 8 x 8 lattice, 7 m across: the far corners are beyond the 6 m range
    (64, [], 2.0, "e13b4933c8ebd5f4a60736a9d5a30588953288b413dac669af3148794e896244", 576),
]


@pytest.mark.parametrize(("robots", "overrides", "duration", "sha256", "scans"), PINNED)
def test_the_published_scans_are_bit_for_bit_the_pinned_ones(robots, overrides, duration, sha256, scans):
    assert published_digest(fleet(robots, overrides), duration) == (sha256, scans)


def test_the_digest_sees_a_one_bit_change():
    digest, _ = published_digest(fleet(4, ["world.lidar.noise_floor_m=0.00050001"]), 2.0)
    assert digest != published_digest(fleet(4), 2.0)[0]
