"""detect_circles against its array form (tests/agents/perception_reference.py): the same
circles, bit for bit, on random scans of housings, chassis spikes, walls, furniture and noise."""

import math

import numpy as np
import pytest

from phalanx.agents import circles
from phalanx.agents.circles import PerceptionParams, ScanGeometry, detect_circles
from tests.agents import perception_reference as ref
from tests.agents import synthetic as S

PARAMS = PerceptionParams(sensor_radius_m=S.RADIUS)


def random_scan(rng: np.random.Generator, beams: int, angle_min: float, increment: float) -> np.ndarray:
    k = int(rng.integers(0, 6))
    dist = rng.uniform(0.15, 5.0, k)
    bearing = rng.uniform(-math.pi, math.pi, k)
    centers = np.column_stack((dist * np.cos(bearing), dist * np.sin(bearing)))
    circles = [(c, S.RADIUS) for c in centers]
    if rng.random() < 0.3:  # something else round, of another size
        circles.append((rng.uniform(-3, 3, 2), rng.uniform(0.01, 0.3)))
    segments = []
    for _ in range(int(rng.integers(0, 3))):  # walls, some seen at a grazing angle
        p = rng.uniform(-4, 4, 2)
        segments.append((p, p + rng.uniform(-3, 3, 2)))
    if rng.random() < 0.3:
        segments += S.rectangle(rng.uniform(-2, 2, 2), rng.uniform(0.1, 0.8, 2), rng.uniform(0, math.pi))
    ranges = S.cast(circles, segments, beams, angle_min, increment)
    hit = ranges > 0
    ranges = np.where(hit, ranges * (1 + 0.002 * rng.standard_normal(beams)), 0.0)
    spikes = hit & (rng.random(beams) < 0.08)  # chassis returns in front of what a beam saw
    ranges[spikes] -= rng.uniform(0.0, 0.12, int(spikes.sum()))
    drop = hit & (rng.random(beams) < 0.02)
    ranges[drop] = 0.0
    return ranges.astype(np.float32)


@pytest.mark.parametrize(
    "layout",
    [
        (S.BEAMS, S.ANGLE_MIN, S.INCREMENT),
        (360, 0.0, 2 * math.pi / 360),
        (180, -1.0, math.radians(1.0)),
        (720, 0.0, math.pi / 360),
    ],
)
@pytest.mark.parametrize("float_returns", [0, 48, 10_000], ids=["arrays", "by-count", "floats"])
def test_detect_circles_equals_its_array_form(layout, float_returns, monkeypatch):
    """Both ways of splitting a scan (per return in floats, or as arrays) find the reference's circles."""
    monkeypatch.setattr(circles, "FLOAT_RETURNS", float_returns)
    beams, angle_min, increment = layout
    geo = ScanGeometry(angle_min, increment, beams)
    rng = np.random.default_rng([beams, int(1000 * abs(angle_min))])
    found = 0
    for _ in range(400):
        ranges = random_scan(rng, beams, angle_min, increment)
        near = None if rng.random() < 0.5 else rng.uniform(-3, 3, (int(rng.integers(0, 4)), 2))
        radius = float(rng.choice([0.3, 1.0, math.inf]))
        got = detect_circles(ranges, geo, PARAMS, near, radius)
        want = ref.detect_circles(ranges, geo, PARAMS, near, radius)
        for a, b in (
            (got.centers, want.centers),
            (got.rho, want.rho),
            (got.beams, want.beams),
            (got.residual, want.residual),
        ):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        found += len(got)
    assert found > 200  # the scans had circles to find
