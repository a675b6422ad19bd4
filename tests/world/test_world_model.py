"""The World contract: time grid, determinism, the ideal sensor, truth, meta and input checks."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import LidarSpec, Scenario, ScenarioFile, WorldSpec, scenario_from_json
from phalanx.wire.messages import RangeBearing, Scan, Truth, VelocityCommand, WorldMeta, unpack_f32
from phalanx.world.model import BEARING_NOISE_RAD, World


def paper(sensor: str = "lidar", **lidar) -> Scenario:
    base = ScenarioFile(sensor=sensor, world=WorldSpec(lidar=LidarSpec(**lidar)))
    return resolve(base)


def command_plan(seed: int, n: int, until: float) -> list[tuple[float, VelocityCommand]]:
    rng = np.random.default_rng(seed)
    times = np.sort(rng.uniform(0, until, 40))
    return [
        (
            float(t),
            VelocityCommand(
                robot=int(rng.integers(1, n + 1)),
                seq=k,
                stamp=0.0,
                vx=float(rng.uniform(-0.3, 0.3)),
                vy=float(rng.uniform(-0.3, 0.3)),
            ),
        )
        for k, t in enumerate(times)
    ]


def run(scenario, seed: int, plan, steps) -> tuple[list, World]:
    """Apply ``plan`` (time, command) while advancing through the sorted times ``steps``."""
    world = World(scenario, np.random.default_rng(seed))
    out = []
    pending = list(plan)
    for t in steps:
        while pending and pending[0][0] <= t:
            tc, c = pending.pop(0)
            out += world.advance(tc)
            world.apply_command(c)
        out += world.advance(t)
    return out, world


def encoded(msgs) -> list[bytes]:
    return [msgspec.msgpack.encode(m) for m in msgs]


@pytest.mark.parametrize("sensor", ["lidar", "ideal"])
def test_many_small_advances_equal_one_big_call_bit_for_bit(sensor):
    scenario = paper(sensor, outlier_probability=0.1)
    plan = command_plan(5, scenario.n, 3.0)
    fine = np.cumsum(np.random.default_rng(9).uniform(0.0005, 0.03, 400))
    fine = list(fine[fine < 4.0]) + [4.0]
    a, wa = run(scenario, 11, plan, fine)
    b, wb = run(scenario, 11, plan, [4.0])
    assert len(a) == len(b) > 50
    assert encoded(a) == encoded(b)
    assert wa.positions.tobytes() == wb.positions.tobytes()
    assert encoded([wa.truth()]) == encoded([wb.truth()])


def test_advancing_to_each_next_scan_time_yields_one_scan_each():
    world = World(paper(), np.random.default_rng(1))
    stamps = []
    for _ in range(12):
        t = world.next_scan_time()
        scans = world.advance(t)
        assert len(scans) == 1 and scans[0].stamp == t
        stamps.append(t)
    assert stamps == sorted(stamps)
    assert world.advance(world.time) == []


def test_same_seed_same_output_other_seed_differs():
    scenario = paper(outlier_probability=0.05)
    plan = command_plan(2, scenario.n, 1.0)
    a, _ = run(scenario, 3, plan, [1.5])
    b, _ = run(scenario, 3, plan, [1.5])
    c, _ = run(scenario, 4, plan, [1.5])
    assert encoded(a) == encoded(b)
    assert encoded(a) != encoded(c)


def test_ideal_ranges_and_bearings_match_geometry():
    scenario = paper("ideal", noise_fraction=0.0, noise_floor_m=0.0)
    world = World(scenario, np.random.default_rng(0))
    for i in range(scenario.n):
        world.apply_command(VelocityCommand(robot=i + 1, seq=0, stamp=0.0, vx=0.1 * (i - 1.5), vy=0.05))
    errors = []
    for _ in range(16):
        (msg,) = world.advance(world.next_scan_time())
        assert isinstance(msg, RangeBearing)
        i = msg.robot - 1
        me = scenario.robots[i]
        assert msg.neighbors == me.neighbors
        p = world.positions  # the world is exactly at the scan's stamp
        h = world.headings[i]
        ranges, bearings = unpack_f32(msg.ranges), unpack_f32(msg.bearings)
        for k, j in enumerate(msg.neighbors):
            rel = p[j - 1] - p[i]
            dist = math.hypot(*rel)
            assert ranges[k] == pytest.approx(dist * (1 + me.range_scale_error) + me.range_bias_m, abs=2e-6)
            # bearing: the neighbour's direction rotated into i's body frame
            body = np.array([[math.cos(h), math.sin(h)], [-math.sin(h), math.cos(h)]]) @ rel
            err = (bearings[k] - math.atan2(body[1], body[0]) + math.pi) % (2 * math.pi) - math.pi
            errors.append(err)
            assert -math.pi <= bearings[k] <= math.pi
    errors = np.array(errors)
    assert np.all(np.abs(errors) < 6 * BEARING_NOISE_RAD)
    assert errors.std() == pytest.approx(BEARING_NOISE_RAD, rel=0.35)


def test_truth_and_meta():
    scenario = paper()
    world = World(scenario, np.random.default_rng(0))
    world.apply_command(VelocityCommand(robot=2, seq=0, stamp=0.0, vx=0.2, vy=0.0))
    world.advance(0.3)
    truth = world.truth()
    assert isinstance(truth, Truth) and truth.stamp == 0.3
    np.testing.assert_allclose(unpack_f32(truth.positions).reshape(-1, 2), world.positions, atol=1e-6)
    np.testing.assert_allclose(unpack_f32(truth.headings), [r.heading_rad for r in scenario.robots], atol=1e-6)
    v = unpack_f32(truth.velocities).reshape(-1, 2)
    assert np.linalg.norm(v[1]) == pytest.approx(0.2, abs=1e-6) and not v[[0, 2, 3]].any()
    meta = world.meta()
    assert isinstance(meta, WorldMeta) and meta.sensor == "lidar" and meta.fleet == scenario.fleet
    assert scenario_from_json(meta.scenario_json) == scenario
    assert world.robot_ids == [1, 2, 3, 4]
    start = np.array([r.position_m for r in scenario.robots])
    np.testing.assert_array_equal(World(scenario, np.random.default_rng(0)).positions, start)


def test_input_checks():
    scenario = paper()
    world = World(scenario, np.random.default_rng(0))
    with pytest.raises(ValueError, match="robot 5"):
        world.apply_command(VelocityCommand(robot=5, seq=0, stamp=0.0, vx=0.0, vy=0.0))
    with pytest.raises(ValueError, match="not finite"):
        world.apply_command(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=math.nan, vy=0.0))
    world.advance(1.0)
    with pytest.raises(ValueError, match="before the world time"):
        world.advance(0.5)
    with pytest.raises(ValueError, match="finite"):
        world.advance(math.inf)
    with pytest.raises(TypeError, match="Generator"):
        World(scenario, 1)
    with pytest.raises(TypeError, match="Scenario"):
        World(ScenarioFile(), np.random.default_rng(0))


def test_scan_type_follows_the_sensor():
    lidar = World(paper("lidar"), np.random.default_rng(0)).advance(0.5)
    ideal = World(paper("ideal"), np.random.default_rng(0)).advance(0.5)
    assert lidar and all(isinstance(s, Scan) for s in lidar)
    assert ideal and all(isinstance(s, RangeBearing) for s in ideal)
    assert [(s.robot, s.stamp) for s in lidar] == [(s.robot, s.stamp) for s in ideal]


def test_a_long_jump_keeps_every_sweep():
    world = World(paper(), np.random.default_rng(0))
    scans = world.advance(10.0)
    per_robot = {r: [s.seq for s in scans if s.robot == r] for r in world.robot_ids}
    assert all(seqs == list(range(1, len(seqs) + 1)) and len(seqs) in (49, 50) for seqs in per_robot.values())


@pytest.mark.parametrize("kinetic, moves_on", [(None, False), (0.005, True)])
def test_stiction_a_moving_robot_keeps_moving_down_to_the_kinetic_threshold(kinetic, moves_on):
    scn = resolve(ScenarioFile(sensor="ideal", world=WorldSpec(friction_kinetic_m_s=kinetic)))
    rate = scn.world.physics_rate_hz
    world = World(scn, np.random.default_rng(0))

    def hold(vx: float, seconds: float) -> float:
        """Command robot 1 at vx [m/s; body] for ``seconds`` and return how far it went [m]."""
        world.apply_command(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=vx, vy=0.0))
        start = world.positions[0].copy()
        world.advance(world.time + seconds)
        return float(np.linalg.norm(world.positions[0] - start))

    assert hold(0.01, 0.5) == 0.0  # at rest: 1 cm/s is below the 1.5 cm/s breakaway
    hold(0.02, 0.5)  # broken away
    moved = hold(0.01, 0.5)  # 1 cm/s once moving: on with stiction, stopped on a hard dead-zone
    expect = 0.01 * 0.5 if moves_on else 0.01 * 1 / rate  # (the 2 cm/s command runs to the next tick)
    assert moved == pytest.approx(expect + (0.02 - 0.01) / rate * moves_on, abs=0.02 / rate)
    assert hold(0.004, 0.5) <= 0.01 / rate + 1e-12  # below the kinetic threshold: it stops
    assert hold(0.01, 0.5) == 0.0  # and at rest again needs the breakaway speed
