"""The swept LIDAR against geometry computed independently (quadratics, dense sampling)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import (
    BodySpec,
    CircleObstacle,
    LidarSpec,
    RectangleObstacle,
    RobotSpec,
    ScenarioFile,
    WallObstacle,
    WorldSpec,
)
from phalanx.wire.messages import Scan, VelocityCommand, unpack_f32
from phalanx.world import lidar as lid
from phalanx.world.model import World

FAR = [(40.0, 40.0), (-40.0, 40.0), (40.0, -40.0)]  # parking spots beyond max range for robots a test does not use
RADIUS = BodySpec().sensor_radius_m
CLEAN = dict(noise_fraction=0.0, noise_floor_m=0.0, outlier_probability=0.0)


def make_world(
    positions, headings_deg, *, lidar=None, obstacles=(), seed=0, phases=None, robot_fields=None, world_fields=None
) -> World:
    positions = list(positions) + FAR[len(positions) - 1 :]
    headings_deg = list(headings_deg) + [0.0] * (4 - len(headings_deg))
    robots = []
    for i in range(4):
        extra = dict(range_bias_m=0.0, range_scale_error=0.0)
        extra.update((robot_fields or {}).get(i + 1, {}))
        robots.append(
            RobotSpec(
                id=i + 1,
                position_m=positions[i],
                heading_deg=headings_deg[i],
                sweep_phase_s=(phases or [0.0] * 4)[i],
                **extra,
            )
        )
    world = WorldSpec(lidar=LidarSpec(**(lidar if lidar is not None else CLEAN)), **(world_fields or {}))
    scenario = resolve(ScenarioFile(world=world, robots=robots, obstacles=list(obstacles), seed=seed))
    return World(scenario, np.random.default_rng(seed))


def first_scan(world: World, robot: int = 1) -> Scan:
    scans = [s for s in world.advance(0.25) if s.robot == robot]
    return scans[0]


def beam_world_angles(scan: Scan, heading_deg: float) -> np.ndarray:
    b = np.arange(len(unpack_f32(scan.ranges)))
    return math.radians(heading_deg) + scan.angle_min + b * scan.angle_increment


def circle_entry(o, angle, c, r) -> float:
    """Smallest positive root of |o + t d - c|^2 = r^2 by the quadratic formula, or nan."""
    d = np.array([math.cos(angle), math.sin(angle)])
    f = np.asarray(o, float) - np.asarray(c, float)
    b, cc = 2 * d @ f, f @ f - r * r
    disc = b * b - 4 * cc
    if disc < 0:
        return math.nan
    roots = sorted([(-b - math.sqrt(disc)) / 2, (-b + math.sqrt(disc)) / 2])
    pos = [t for t in roots if t > 0]
    return pos[0] if pos else math.nan


def test_scan_message_layout():
    world = make_world([(0, 0), (1, 0)], [0, 0], phases=[0.05, 0.1, 0.0, 0.0])
    scans = world.advance(0.5)
    assert [s.stamp for s in scans] == sorted(s.stamp for s in scans)
    s1 = [s for s in scans if s.robot == 1]
    assert [s.seq for s in s1] == [1, 2]
    assert s1[0].stamp == pytest.approx(0.05 + 0.2 * 359 / 360)
    assert s1[1].stamp - s1[0].stamp == pytest.approx(0.2)
    assert s1[0].angle_min == 0.0 and s1[0].angle_increment == pytest.approx(2 * math.pi / 360)
    assert s1[0].sweep_period == 0.2 and len(unpack_f32(s1[0].ranges)) == 360
    assert world.next_scan_time() > 0.5


def test_ranges_to_a_neighbour_circle_match_the_quadratic():
    heading = 23.0
    o, c = (0.1, -0.2), (0.9, 0.35)
    world = make_world([o, c], [heading, -70.0])
    scan = first_scan(world)
    ranges = unpack_f32(scan.ranges)
    expected = np.array([circle_entry(o, a, c, RADIUS) for a in beam_world_angles(scan, heading)])
    hit = ~np.isnan(expected)
    assert hit.sum() >= 3
    np.testing.assert_allclose(ranges[hit], expected[hit], atol=2e-6)  # float32 on the wire
    assert np.all(ranges[~hit] == 0.0)


def test_nearest_beam_returns_centre_distance_minus_radius():
    rng = np.random.default_rng(3)
    for _ in range(5):
        heading = rng.uniform(-180, 180)
        bearing = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(0.5, 0.8)
        c = (dist * math.cos(bearing), dist * math.sin(bearing))
        world = make_world([(0, 0), c], [heading, rng.uniform(-180, 180)])
        scan = first_scan(world)
        ranges = unpack_f32(scan.ranges)
        rel = (bearing - math.radians(heading)) % (2 * math.pi)
        nearest = int(round(rel / scan.angle_increment)) % 360
        assert ranges[nearest] == pytest.approx(dist - RADIUS, abs=1e-3)


def test_wall_occludes_the_neighbour():
    wall = WallObstacle(start_m=(0.5, -1.0), end_m=(0.5, 1.0))
    world = make_world([(0, 0), (1, 0)], [0, 0], obstacles=[wall])
    ranges = unpack_f32(first_scan(world).ranges)
    angles = np.arange(360) * 2 * math.pi / 360
    toward_wall = np.abs(np.tan(angles)) * 0.5 <= 1.0
    toward_wall &= np.cos(angles) > 0
    np.testing.assert_allclose(ranges[toward_wall], 0.5 / np.cos(angles[toward_wall]), rtol=1e-6)
    assert ranges[0] == pytest.approx(0.5)  # not 1 - radius: the neighbour is hidden
    assert np.all(ranges[~toward_wall] == 0.0)


def test_circle_and_rectangle_obstacles():
    obstacles = [
        CircleObstacle(center_m=(0.0, 2.0), radius_m=0.5),
        RectangleObstacle(center_m=(-2.0, 0.0), size_m=(1.0, 0.4), angle_deg=90.0),
    ]
    world = make_world([(0, 0)], [0], obstacles=obstacles)
    ranges = unpack_f32(first_scan(world).ranges)
    assert ranges[90] == pytest.approx(1.5, abs=1e-6)
    # rotated 90 deg: 0.4 m wide along x, so its near face is at x = -1.8
    assert ranges[180] == pytest.approx(1.8, abs=1e-6)
    assert ranges[270] == 0.0


def sample_entry(o, angle, centre, heading, length, width, step=2e-4, reach=2.0) -> float:
    """Distance at which a beam first enters a rotated rectangle, by dense sampling."""
    t = np.arange(step, reach, step)
    pts = np.asarray(o) + t[:, None] * np.array([math.cos(angle), math.sin(angle)])
    rel = pts - np.asarray(centre)
    u = np.array([math.cos(heading), math.sin(heading)])
    along = rel @ u
    across = rel @ np.array([-u[1], u[0]])
    inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
    return float(t[np.argmax(inside)]) if inside.any() else math.nan


def test_chassis_spikes_at_the_outlier_probability():
    p = 0.2
    body = BodySpec()
    h2 = math.radians(90.0)
    c2 = np.array([1.0, 0.0])
    world = make_world([(0, 0), tuple(c2)], [0, 90.0], lidar=dict(CLEAN, outlier_probability=p))
    chassis_centre = c2 - body.chassis_offset_m * np.array([math.cos(h2), math.sin(h2)])
    angles = np.arange(360) * 2 * math.pi / 360
    entry = np.array(
        [sample_entry((0, 0), a, chassis_centre, h2, body.chassis_length_m, body.chassis_width_m) for a in angles]
    )
    housing = np.array([circle_entry((0, 0), a, c2, body.sensor_radius_m) for a in angles])
    crosses = ~np.isnan(entry) & ~(housing < entry)
    assert crosses.sum() > 15

    scans = [s for s in world.advance(20.0) if s.robot == 1]
    ranges = np.array([unpack_f32(s.ranges) for s in scans])
    spikes = np.abs(ranges[:, crosses] - entry[crosses]) < 1e-3
    rate = spikes.mean()
    sigma = math.sqrt(p * (1 - p) / spikes.size)
    assert abs(rate - p) < 5 * sigma
    # a beam that passes over the chassis sees the housing behind it, or nothing
    passed = ranges[:, crosses][~spikes]
    behind = np.broadcast_to(housing[crosses], ranges[:, crosses].shape)[~spikes]
    assert np.all((passed == 0.0) | (np.abs(passed - behind) < 1e-5))
    # beams that never cross a chassis never spike
    assert np.all(ranges[:, ~crosses & np.isnan(housing)] == 0.0)


def test_no_spikes_when_the_probability_is_zero():
    world = make_world([(0, 0), (1, 0)], [0, 90.0])
    ranges = np.array([unpack_f32(s.ranges) for s in world.advance(5.0) if s.robot == 1])
    assert set(np.flatnonzero(ranges.any(axis=0))) == {358, 359, 0, 1, 2}


def test_bias_and_scale_error():
    c = (0.7, 0.0)
    fields = {1: dict(range_bias_m=0.01, range_scale_error=0.02)}
    world = make_world([(0, 0), c], [0, 0], robot_fields=fields)
    ranges = unpack_f32(first_scan(world).ranges)
    for b in (0, 1, 359):
        true = circle_entry((0, 0), b * 2 * math.pi / 360, c, RADIUS)
        assert ranges[b] == pytest.approx(true * 1.02 + 0.01, abs=2e-6)


def test_noise_and_range_limits():
    lidar = dict(noise_fraction=0.002, noise_floor_m=0.0005, outlier_probability=0.0, max_range_m=3.0)
    obstacles = [
        WallObstacle(start_m=(2.0, -0.5), end_m=(2.0, 0.5)),
        WallObstacle(start_m=(-4.0, -1.0), end_m=(-4.0, 1.0)),
    ]
    world = make_world([(0, 0)], [0], lidar=lidar, obstacles=obstacles)
    ranges = np.array([unpack_f32(s.ranges)[0] for s in world.advance(40.0) if s.robot == 1])
    assert len(ranges) == 200
    assert ranges.mean() == pytest.approx(2.0, abs=5 * 0.0041 / math.sqrt(200))
    assert ranges.std() == pytest.approx(math.hypot(0.004, 0.0005), rel=0.2)
    far = np.array([unpack_f32(s.ranges)[180] for s in world.advance(42.0) if s.robot == 1])
    assert np.all(far == 0.0)  # 4 m wall beyond the 3 m range


def test_beams_are_cast_at_their_own_times():
    """A neighbour passing at 1 m/s is seen where it was when each beam was taken."""
    speed = 1.0
    world = make_world([(0, 0), (1.0, -0.3)], [0, 0], world_fields=dict(command_timeout_s=5.0))
    world.apply_command(VelocityCommand(robot=2, seq=0, stamp=0.0, vx=0.0, vy=speed))
    scans = [s for s in world.advance(1.0) if s.robot == 1]
    checked = 0
    for scan in scans[1:]:
        ranges = unpack_f32(scan.ranges)
        for b in np.flatnonzero(ranges):
            t_b = scan.stamp - (359 - b) * scan.sweep_period / 360
            angle = b * scan.angle_increment
            hit = ranges[b] * np.array([math.cos(angle), math.sin(angle)])
            c_then = np.array([1.0, -0.3 + speed * (t_b - 0.01)])
            c_stamp = np.array([1.0, -0.3 + speed * (scan.stamp - 0.01)])
            assert np.linalg.norm(hit - c_then) == pytest.approx(RADIUS, abs=1e-5)
            checked += 1
            if scan.stamp - t_b > 0.05:
                assert np.linalg.norm(hit - c_stamp) > RADIUS + 0.03
    assert checked >= 10


def test_moving_sensor_casts_from_where_it_was():
    world = make_world([(0, 0), (0.0, 1.0)], [0, 0], world_fields=dict(command_timeout_s=5.0))
    world.apply_command(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.5, vy=0.0))
    scan = [s for s in world.advance(0.45) if s.robot == 1][1]
    ranges = unpack_f32(scan.ranges)
    for b in np.flatnonzero(ranges):
        t_b = scan.stamp - (359 - b) * scan.sweep_period / 360
        o = np.array([0.5 * (t_b - 0.01), 0.0])
        assert ranges[b] == pytest.approx(circle_entry(o, b * scan.angle_increment, (0.0, 1.0), RADIUS), abs=2e-6)


def test_cast_pairs_pure_function():
    body = BodySpec()
    angles = lid.beam_angles(0.0, 8)
    dx, dy = np.cos(angles), np.sin(angles)
    ox = np.zeros(8)
    beam = np.arange(8)
    target = (np.full(8, 2.0), np.zeros(8))
    none = lid.obstacles_from_spec([])
    true = lid.cast_pairs(ox, ox, dx, dy, (beam, *target), None, body, none)
    assert true[0] == pytest.approx(2.0 - body.sensor_radius_m)
    assert np.all(np.isinf(true[1:]))
    heading = (np.ones(8), np.zeros(8))
    spikes = lid.cast_pairs(ox, ox, dx, dy, (beam[:0], *(a[:0] for a in target)), (beam, *target, *heading), body, none)
    assert spikes[0] == pytest.approx(2.0 - body.chassis_offset_m - body.chassis_length_m / 2)
    assert np.all(np.isinf(spikes[1:]))
    measured = lid.measure(np.array([1.0, np.inf, 0.1, 7.0]), 0.0, 0.0, LidarSpec(), np.zeros(4))
    np.testing.assert_array_equal(measured, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="no length"):
        lid.obstacles_from_spec([WallObstacle(start_m=(1.0, 1.0), end_m=(1.0, 1.0))])


def test_many_commands_within_a_sweep_keep_the_beam_timing_exact():
    """A new command every physics tick (well past the history's length): hits still lie on the
    neighbour where a plain tick-by-tick integration puts it at each beam's time."""
    rate = 100.0
    world = make_world([(0, 0), (0.8, 0.0)], [0, 30.0])
    h2 = math.radians(30.0)
    vel = {}
    scans = []
    for k in range(150):
        t = k / rate
        scans += world.advance(t)
        vy = (-1) ** k * (0.1 + 0.05 * (k % 7))  # changes every tick, always above the dead-zone
        world.apply_command(VelocityCommand(robot=2, seq=k, stamp=0.0, vx=0.0, vy=vy))
        vel[k + 1] = (-math.sin(h2) * vy, math.cos(h2) * vy)  # latched at the next tick
    scans = [s for s in scans + world.advance(1.5) if s.robot == 1]

    p = np.array([0.8, 0.0])
    ticks = [p.copy()]
    for k in range(0, 200):
        p = p + np.array(vel.get(k, (0.0, 0.0))) * (1 / rate)
        ticks.append(p.copy())

    def where(t):
        k = math.floor(t * rate + 1e-9)
        return ticks[k] + np.array(vel.get(k, (0.0, 0.0))) * (t - k / rate)

    checked = 0
    for scan in scans[2:]:
        ranges = unpack_f32(scan.ranges)
        for b in np.flatnonzero(ranges):
            t_b = scan.stamp - (359 - b) * scan.sweep_period / 360
            angle = b * scan.angle_increment
            hit = ranges[b] * np.array([math.cos(angle), math.sin(angle)])
            assert np.linalg.norm(hit - where(t_b)) == pytest.approx(RADIUS, abs=1e-5)
            checked += 1
    assert checked >= 20
