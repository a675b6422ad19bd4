"""The bytes the world publishes are pinned: sha256 of every scan of a fixed seed, recorded before
the ray casting learned to cull bodies beyond the LIDAR's range (the culled world must publish
the same bits as the one that cast every beam against every body)."""

from __future__ import annotations

import pytest

from tests.world.scripted import fleet, published_digest

PINNED = [
    # robots, overrides, simulated s, sha256 of the scan samples, scans
    (4, [], 10.0, "a5a40eff078c9f2feb3e346aae3a2be57050607d494d9c1322bd62601effc648", 196),
    (16, [], 10.0, "fe64e784c048824094e8fd3838a839cb335d6bb3a071b5d33994153d44b65919", 784),
    (4, ['sensor="ideal"'], 10.0, "7ab3a6c957f66688041d1ec92cd3a15604a9118bd215590f8d5a9f4a2e81d80d", 196),
    (16, ['sensor="ideal"'], 10.0, "60800e3f63ed5b96ee282577f400dce2d84d27772690ba103984f5235aa472b7", 784),
    (16, ['world.base="deadzone"'], 10.0, "7927a9920f53ee32673f9b993ed54e9f1406203c037f84780faa2db316fa2c25", 784),
    # 8 x 8 lattice, 7 m across: the far corners are beyond the 6 m range
    (64, [], 2.0, "4d7772c9ef636bb06b2a0cbb2432e121998f06c57bf47494b2c3424d72670d5c", 576),
]


@pytest.mark.parametrize(("robots", "overrides", "duration", "sha256", "scans"), PINNED)
def test_the_published_scans_are_bit_for_bit_the_pinned_ones(robots, overrides, duration, sha256, scans):
    assert published_digest(fleet(robots, overrides), duration) == (sha256, scans)


def test_the_digest_sees_a_one_bit_change():
    digest, _ = published_digest(fleet(4, ["world.lidar.noise_floor_m=0.00050001"]), 2.0)
    assert digest != published_digest(fleet(4), 2.0)[0]
