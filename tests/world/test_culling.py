"""The ray casting leaves out what cannot change a reading, and only that: robots beyond the
range where every reading is no return, and beams that cannot enter a robot's disc. Checked
against independent computations and against the same world casting every pair."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.scenario.schema import LidarSpec
from phalanx.world import lidar as lid
from phalanx.world import model as world_model
from tests.world.scripted import fleet, published_digest


def test_beyond_the_range_cut_every_reading_is_no_return():
    rng = np.random.default_rng(3)
    lidar = LidarSpec(noise_fraction=0.01, noise_floor_m=0.002)
    for scale, bias in [(0.0, 0.0), (-0.02, 0.05), (0.03, -0.04)]:
        normals = rng.standard_normal(360) * 2.0
        cut = lid.range_cut(normals, scale, bias, lidar)
        assert lidar.max_range_m * 0.9 < cut < lidar.max_range_m * 1.2
        beyond = np.linspace(cut, cut + 3.0, 360)
        assert not lid.measure(beyond, scale, bias, lidar, normals).any()
        # and the cut is tight: just short of it, some reading of the same draws returns
        short = np.full(360, 0.97 * cut)
        assert lid.measure(short, scale, bias, lidar, normals).any()


def test_no_range_cut_when_the_noise_could_outgrow_the_range():
    assert lid.range_cut(np.array([-300.0]), 0.0, 0.0, LidarSpec(noise_fraction=0.01)) == math.inf


def _brute_force_beams(ox, oy, heading, beams, cx, cy, radius):
    """Beams whose ray (a half-line) meets the disc, from a fine sampling of the disc."""
    angles = lid.beam_angles(heading, beams)
    hits = set()
    for b, a in enumerate(angles):
        d = np.array([math.cos(a), math.sin(a)])
        w = np.array([cx - ox, cy - oy])
        along = w @ d
        across = abs(w[0] * d[1] - w[1] * d[0])
        if across <= radius and (along > 0 or np.hypot(*w) <= radius):
            hits.add(b)
    return hits


@pytest.mark.parametrize("seed", range(5))
def test_the_windows_hold_every_beam_that_can_enter_the_disc(seed):
    rng = np.random.default_rng(seed)
    beams = 360
    tx, ty = rng.uniform(-4, 4, 30), rng.uniform(-4, 4, 30)
    radius = rng.uniform(0.02, 0.6)
    heading = rng.uniform(-4, 4)
    ((lo, count),) = lid.beam_windows(0.1, -0.2, heading, beams, tx, ty, (radius,))
    k, beam = lid.expand_windows(lo, count, beams)
    for t in range(30):
        window = set(beam[k == t].tolist())
        needed = _brute_force_beams(0.1, -0.2, heading, beams, tx[t], ty[t], radius)
        assert needed <= window, t
        # conservative by a few beams, not by the whole sweep (unless the sensor is in the disc)
        inside = math.hypot(tx[t] - 0.1, ty[t] + 0.2) <= radius
        assert inside or len(window) <= len(needed) + 6, t


def _count_kept(monkeypatch) -> list[int]:
    """Record how many other robots each sweep casts against."""
    kept: list[int] = []
    within = world_model.World._within_range

    def counting(self, *args):
        out = within(self, *args)
        kept.append(len(out[0]))
        return out

    monkeypatch.setattr(world_model.World, "_within_range", counting)
    return kept


def _cast_everything(monkeypatch):
    """The world with culling turned off: every robot in range, every beam in every window."""
    monkeypatch.setattr(world_model.lid, "range_cut", lambda *a: math.inf)
    monkeypatch.setattr(
        world_model.lid,
        "beam_windows",
        lambda ox, oy, heading, beams, tx, ty, radii: [
            (np.zeros(len(tx), dtype=np.int64), np.full(len(tx), beams, dtype=np.int64)) for _ in radii
        ],
    )


@pytest.mark.parametrize("overrides", [[], ["world.lidar.max_range_m=2.5", "world.lidar.outlier_probability=0.3"]])
def test_a_large_fleet_publishes_what_casting_every_pair_publishes(monkeypatch, overrides):
    # 100 robots, 9 m across: most of the fleet is beyond the range of most sensors
    scn = fleet(100, ["formation.side_m=0.9", *overrides])
    kept = _count_kept(monkeypatch)
    culled = published_digest(scn, 0.6)
    assert sum(kept) < 0.9 * len(kept) * 99  # the culling left out robots
    with monkeypatch.context() as m:
        _cast_everything(m)
        assert published_digest(scn, 0.6) == culled


def test_a_teleport_during_a_sweep_is_cast_exactly(monkeypatch):
    scn = fleet(64)

    def run():
        from phalanx.build import world_model as build_model

        world = build_model(scn)
        out = []
        for k in range(1, 20):
            if k == 7:
                world.teleport(5, (-10.0, 3.0))  # far away: robots near it culled it a moment ago
            if k == 12:
                world.teleport(5, tuple(world.positions[6] + (0.5, 0.0)))  # and right back among them
            out.extend(s.ranges for s in world.advance(0.05 * k))
        return out

    culled = run()
    with monkeypatch.context() as m:
        _cast_everything(m)
        assert run() == culled


def test_a_robot_alone_in_range_and_a_generator_that_cannot_jump(monkeypatch):
    # robot 1 kicked 30 m away: no robot is in its range, and it in no one's; MT19937 has no advance()
    scn = fleet(16)
    from phalanx.world.model import World

    def run(rng):
        world = World(scn, rng)
        world.teleport(1, (-30.0, 0.0))
        world.advance(0.5)
        return [s.ranges for s in world.advance(1.5)]

    mt = run(np.random.Generator(np.random.MT19937(5)))
    with monkeypatch.context() as m:
        _cast_everything(m)
        assert run(np.random.Generator(np.random.MT19937(5))) == mt
