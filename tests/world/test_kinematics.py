"""Kinematics on the fixed physics grid, checked against hand-written integration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import RobotSpec, ScenarioFile, WorldSpec
from phalanx.wire.messages import VelocityCommand
from phalanx.world import kinematics as kin
from phalanx.world.model import World
from tests.world import kinematics_reference as ref

RATE = 100.0
START = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]


def make_world(headings_deg=(0.0, 30.0, 135.0, -100.0), **world_fields) -> World:
    robots = [RobotSpec(id=i + 1, position_m=START[i], heading_deg=headings_deg[i]) for i in range(4)]
    world = WorldSpec(physics_rate_hz=RATE, **world_fields)
    scenario = resolve(ScenarioFile(sensor="ideal", world=world, robots=robots))
    return World(scenario, np.random.default_rng(0))


def cmd(robot: int, vx: float, vy: float, seq: int = 0) -> VelocityCommand:
    return VelocityCommand(robot=robot, seq=seq, stamp=123.0, vx=vx, vy=vy)


def by_hand(heading_deg: float, vx: float, vy: float) -> np.ndarray:
    """Body velocity rotated into the world frame, written out."""
    h = math.radians(heading_deg)
    return np.array([math.cos(h) * vx - math.sin(h) * vy, math.sin(h) * vx + math.cos(h) * vy])


def test_rigid_body_motion_in_world_frame():
    headings = (0.0, 30.0, 135.0, -100.0)
    body = [(0.3, 0.0), (0.0, 0.2), (-0.1, 0.25), (0.2, -0.2)]
    world = make_world(headings)
    for i, (vx, vy) in enumerate(body):
        world.apply_command(cmd(i + 1, vx, vy))
    world.advance(0.5)
    moved = 0.5 - 1 / RATE  # latched at the first tick after t = 0
    for i in range(4):
        v = by_hand(headings[i], *body[i])
        np.testing.assert_allclose(world.positions[i], np.array(START[i]) + v * moved, atol=1e-12)
        np.testing.assert_allclose(world.velocities[i], v, atol=1e-15)
    np.testing.assert_allclose(world.headings, np.radians(headings))


def test_speed_saturation_keeps_direction():
    world = make_world(max_speed_m_s=0.5)
    world.apply_command(cmd(1, 3.0, 4.0))
    world.advance(0.2)
    np.testing.assert_allclose(world.velocities[0], [0.3, 0.4], atol=1e-15)
    np.testing.assert_allclose(world.positions[0], np.array([0.3, 0.4]) * (0.2 - 0.01), atol=1e-12)


def test_friction_deadzone():
    world = make_world(friction_deadzone_m_s=0.015)
    world.apply_command(cmd(1, 0.01, 0.01))  # 1.41 cm/s: below the dead-zone
    world.apply_command(cmd(2, 0.012, 0.012))  # 1.70 cm/s: above it
    world.advance(0.5)
    np.testing.assert_array_equal(world.positions[0], START[0])
    np.testing.assert_array_equal(world.velocities[0], [0.0, 0.0])
    assert np.hypot(*world.velocities[1]) == pytest.approx(0.012 * math.sqrt(2))


def test_watchdog_stops_a_robot_and_zero_order_hold_before():
    world = make_world(command_timeout_s=0.6)
    world.apply_command(cmd(1, 0.5, 0.0))
    world.advance(0.3)
    assert world.positions[0][0] == pytest.approx(0.5 * 0.29, abs=1e-12)  # still moving on the held command
    world.advance(0.6)
    assert world.velocities[0][0] == 0.5  # tick 60: the command is exactly 0.6 s old, not yet stale
    world.advance(0.61)
    assert world.velocities[0][0] == 0.0  # tick 61: older than the timeout
    world.advance(3.0)
    assert world.positions[0][0] == pytest.approx(0.5 * (0.61 - 0.01), abs=1e-12)


def test_fresh_commands_keep_a_robot_moving():
    world = make_world(command_timeout_s=0.3)
    for k in range(10):
        world.apply_command(cmd(1, 0.0, 0.2, seq=k))
        world.advance(0.2 * (k + 1))
    assert world.velocities[0][1] == pytest.approx(0.2)
    assert world.positions[0][1] == pytest.approx(0.2 * (2.0 - 0.01), abs=1e-12)


def test_command_takes_effect_at_the_first_tick_after_it_is_applied():
    world = make_world()
    world.advance(0.123)
    world.apply_command(cmd(1, 1.0, 0.0))
    world.advance(0.129)
    assert world.positions[0][0] == 0.0  # tick 13 (0.13 s) has not come yet
    world.advance(0.5)
    assert world.positions[0][0] == pytest.approx(0.5 - 0.13, abs=1e-12)


def test_matches_tick_by_tick_integration():
    """Random commands at random times; a plain per-tick loop is the reference."""
    rng = np.random.default_rng(7)
    headings = (10.0, -45.0, 170.0, 90.0)
    timeout = 0.35
    world = make_world(headings, command_timeout_s=timeout, max_speed_m_s=0.8, friction_deadzone_m_s=0.02)
    events = sorted(
        (float(t), int(r), *rng.uniform(-1, 1, 2)) for t, r in zip(rng.uniform(0, 3, 60), rng.integers(1, 5, 60))
    )
    for t, r, vx, vy in events:
        world.advance(t)
        world.apply_command(cmd(r, vx, vy))
    world.advance(4.0)

    p = np.array(START, dtype=float)
    v = np.zeros((4, 2))
    last = [None] * 4
    pending = list(events)
    for k in range(1, 401):
        t_k = k / RATE
        while pending and pending[0][0] < t_k - 1e-12:
            t, r, vx, vy = pending.pop(0)
            last[r - 1] = (t, vx, vy)
        for i in range(4):
            if last[i] is None or t_k - last[i][0] > timeout + 1e-12:
                v[i] = 0.0
                continue
            _, vx, vy = last[i]
            speed = math.hypot(vx, vy)
            gain = 0.0 if speed < 0.02 else min(1.0, 0.8 / speed)
            v[i] = by_hand(headings[i], vx * gain, vy * gain)
        p = p + v * (1 / RATE)  # p at tick k+1 from the velocity latched at tick k
        if k == 399:
            p_400 = p.copy()
    np.testing.assert_allclose(world.positions, p_400, atol=1e-10)


def test_pure_functions():
    h = np.radians([0.0, 90.0, -30.0])
    u = np.array([[1.0, 0.0], [1.0, 0.0], [0.5, 2.0]])
    np.testing.assert_allclose(ref.body_to_world(u, h)[1], [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(ref.world_to_body(ref.body_to_world(u, h), h), u, atol=1e-15)
    np.testing.assert_allclose(ref.rotation(h) @ u[:, :, None], ref.body_to_world(u, h)[:, :, None], atol=1e-15)
    a = ref.actuate([[0.0, 0.0], [0.01, 0.0], [2.0, 0.0], [0.3, -0.4]], max_speed=1.0, deadzone=0.015)
    np.testing.assert_allclose(a, [[0, 0], [0, 0], [1.0, 0], [0.3, -0.4]])
    assert ref.latch_tick(0.0, RATE) == 1
    assert ref.latch_tick(0.29, RATE) == 30
    assert kin.watchdog_tick(0.0, 0.6, RATE) == 61
    with pytest.raises(ValueError, match="max_speed"):
        ref.actuate([[1.0, 0.0]], max_speed=0.0, deadzone=0.0)
    with pytest.raises(ValueError, match="headings"):
        ref.body_to_world([[1.0, 0.0]], [0.0, 1.0])


def test_scalar_command_path_matches_the_vector_functions():
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.uniform(-1.5, 1.5, 2) * rng.choice([1.0, 0.01])
        h = rng.uniform(-math.pi, math.pi)
        vector = ref.body_to_world(ref.actuate([u], 1.0, 0.015), [h])[0]
        np.testing.assert_allclose(kin.command_velocity(u[0], u[1], h, 1.0, 0.015), vector, atol=1e-15)


def test_motion_relatch_is_continuous_and_stops_at_the_watchdog():
    m = kin.Motion.at_rest([(0.0, 0.0), (1.0, 1.0)])
    m = kin.relatch(m, [0], 0.1, [(1.0, 0.0)], [0.5])
    np.testing.assert_allclose(kin.positions_at(m, 0.3), [[0.2, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(kin.positions_at(m, [0.5, 2.0])[:, 0], [[0.4, 0.0], [0.4, 0.0]])
    np.testing.assert_allclose(kin.velocities_at(m, [0.49, 0.5])[:, 0], [[1.0, 0.0], [0.0, 0.0]])
    m2 = kin.relatch(m, [0], 0.3, [(0.0, -1.0)], [np.inf])
    np.testing.assert_allclose(kin.positions_at(m2, 0.3), kin.positions_at(m, 0.3))
    np.testing.assert_allclose(kin.positions_at(m2, 1.3)[0], [0.2, -1.0])
    assert m.start[0] == 0.1  # the input motion is unchanged
    with pytest.raises(ValueError, match="forward in time"):
        kin.relatch(m2, [0], 0.2, [(0.0, 0.0)], [np.inf])
