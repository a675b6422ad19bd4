"""The PI base (``world.base = "pi"``): its wheel-speed loop against analytic results and an
independent integration of the same equations, and the world's use of it (every tick, the
watchdog, chunks that do not change the result).
"""

from __future__ import annotations

import dataclasses
import math

import msgspec
import numpy as np
import pytest

from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import ScenarioFile, WheelLoopSpec, WorldSpec
from phalanx.wire.messages import VelocityCommand
from phalanx.world import kinematics as kin
from phalanx.world.model import World

RATE_HZ = 200.0
LOOP = kin.WheelLoop(kp=0.5, ki=5.0, tau=0.1, static=0.015, kinetic=0.010, stribeck=0.0, max_speed=1.0, dt=1 / RATE_HZ)
NEVER = np.array([2**62])


def one_robot(command_m_s: float, seconds: float, loop: kin.WheelLoop = LOOP) -> tuple[kin.WheelLoopState, np.ndarray]:
    """One base at rest commanded at ``command_m_s`` along x for ``seconds``: state, x speeds per tick."""
    state, v = kin.wheel_loop_run(
        kin.WheelLoopState.at_rest(1), np.array([[command_m_s, 0.0]]), loop, 1, round(seconds / loop.dt), NEVER
    )
    return state, v[:, 0, 0]


def reference(command: float, seconds: float, loop: kin.WheelLoop, substeps: int = 50) -> tuple[list[float], float]:
    """The same equations written out for one robot on one axis, integrated with classical RK4 at
    ``substeps`` steps per physics tick (the stick/slip switch decided once per tick, from the
    state at its start, as the world does). Returns the breakaway times [s] and the distance [m]."""
    v = z = x = 0.0
    dt = loop.dt
    h = dt / substeps
    breakaways: list[float] = []

    def f(y: np.ndarray) -> np.ndarray:
        vv, zz, _ = y
        err = command - vv
        return np.array([(loop.kp * err + zz - vv) / loop.tau, loop.ki * err, vv])

    for k in range(round(seconds / dt)):
        e = command - v
        drive = loop.kp * e + z + loop.ki * dt * e
        runs = abs(drive) > (loop.kinetic if v != 0.0 else loop.static)
        if not runs:  # the floor holds the wheels; the integrator winds on
            z += loop.ki * dt * e
            v = 0.0
            continue
        if v == 0.0:
            breakaways.append(k * dt)
        y = np.array([v, z, x])
        for _ in range(substeps):
            k1 = f(y)
            k2 = f(y + h / 2 * k1)
            k3 = f(y + h / 2 * k2)
            k4 = f(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        v, z, x = (float(c) for c in y)
    return breakaways, x


def test_a_slow_command_breaks_away_when_the_integrator_reaches_the_breakaway():
    """At rest the drive is kp u + ki u t: the robot slips off when that passes 1.5 cm/s."""
    u = 0.004
    _, v = one_robot(u, 2.0)
    first = int(np.argmax(v > 0))
    # discrete: the drive at tick k (1-based) is kp u + k ki dt u
    k_star = math.floor((LOOP.static - LOOP.kp * u) / (LOOP.ki * LOOP.dt * u)) + 1
    assert first + 1 == k_star
    assert first * LOOP.dt == pytest.approx((LOOP.static - LOOP.kp * u) / (LOOP.ki * u), abs=LOOP.dt)
    assert np.all(v[:first] == 0.0)


def test_a_fast_command_is_tracked_with_no_steady_error():
    """Above the breakaway the loop settles at v = u with the integrator holding the drive at u."""
    u = 0.05
    state, v = one_robot(u, 10.0)
    assert v[-1] == pytest.approx(u, rel=1e-6)
    assert state.integral[0, 0] == pytest.approx(u, rel=1e-6)
    assert np.all(v[1:] > 0)  # never stuck once moving


@pytest.mark.parametrize("u", [0.002, 0.005])
def test_stick_slip_matches_an_independent_fine_integration(u):
    """Under the breakaway the base stick-slips; its slips and its distance match RK4 at 10 kHz
    of the same equations."""
    seconds = 20.0
    _, v = one_robot(u, seconds)
    starts = np.flatnonzero((v[1:] > 0) & (v[:-1] == 0)) + 1
    ref_starts, ref_x = reference(u, seconds, LOOP)
    assert len(starts) >= 3 and len(ref_starts) >= 3  # it sticks and slips again
    assert starts[0] * LOOP.dt == pytest.approx(ref_starts[0], abs=LOOP.dt)  # the first breakaway
    period, ref_period = np.diff(starts).mean() * LOOP.dt, np.diff(ref_starts).mean()
    assert period == pytest.approx(ref_period, rel=0.03)  # explicit Euler at 200 Hz against RK4 at 10 kHz
    # the distance differs by what each grip loses: the integrator is fed the speed of the tick
    # before, the wheels stand (8 % at 2 mm/s, where there are most slips per millimetre)
    assert v.sum() * LOOP.dt == pytest.approx(ref_x, rel=0.1)


def test_the_mean_speed_under_the_breakaway_is_the_command():
    """The integrator holds the mean speed to the command, stick-slip or not (from the first
    breakaway on: before it the robot stands while the integrator winds up)."""
    for u in (0.001, 0.003, 0.008, 0.02):
        _, v = one_robot(u, 120.0)
        first = int(np.argmax(v > 0))
        assert v[first:].mean() == pytest.approx(u, rel=0.02), u
    _, v = one_robot(0.003, 120.0)
    assert 0.2 < np.mean(v > 0) < 0.9  # stick-slip: moving part of the time only


def test_robots_step_together_as_they_step_alone():
    commands = np.array([[0.003, 0.001], [-0.02, 0.0], [0.0, 0.0], [0.3, -0.4]])
    watchdog = np.array([2**62, 300, 2**62, 500])
    together, v_all = kin.wheel_loop_run(kin.WheelLoopState.at_rest(4), commands, LOOP, 1, 800, watchdog)
    for i in range(4):
        alone, v_one = kin.wheel_loop_run(
            kin.WheelLoopState.at_rest(1), commands[i : i + 1], LOOP, 1, 800, watchdog[i : i + 1]
        )
        assert np.array_equal(v_all[:, i], v_one[:, 0])
        assert np.array_equal(together.integral[i], alone.integral[0])


def test_the_integrator_is_kept_across_commands_and_reset_by_the_watchdog():
    state, _ = kin.wheel_loop_run(kin.WheelLoopState.at_rest(1), np.array([[0.05, 0.0]]), LOOP, 1, 400, NEVER)
    wound = state.integral.copy()
    # a new command starts from the integrator as it was (the first tick moves it by ki dt e only)
    after, _ = kin.wheel_loop_run(state, np.array([[0.02, 0.0]]), LOOP, 401, 1, NEVER)
    e = 0.02 - state.velocity[0, 0]
    assert after.integral[0, 0] == pytest.approx(wound[0, 0] + LOOP.ki * LOOP.dt * e)
    # the watchdog at tick 402: drive off, integrator zero, the base coasts down and stops
    stopped, v = kin.wheel_loop_run(after, np.array([[0.02, 0.0]]), LOOP, 402, 200, np.array([402]))
    assert stopped.enabled[0] == 0.0 and np.all(stopped.integral == 0.0)
    assert v[0, 0, 0] < after.velocity[0, 0] and np.all(v[-100:] == 0.0)


def test_a_stribeck_floor_lowers_the_threshold_with_speed():
    loop = dataclasses.replace(LOOP, kinetic=0.003, stribeck=0.005)
    f = kin.friction_speed(np.array([0.0, 1e-9, 0.005, 0.05]), loop)
    assert f[0] == 0.015 and f[1] == pytest.approx(0.015)
    assert f[2] == pytest.approx(0.003 + 0.012 * math.exp(-1.0))
    assert f[3] == pytest.approx(0.003)


def pi_world(**world) -> World:
    spec = WorldSpec(base="pi", physics_rate_hz=RATE_HZ, friction_kinetic_m_s=0.010, pi=WheelLoopSpec(), **world)
    return World(resolve(ScenarioFile(sensor="ideal", world=spec)), np.random.default_rng(0))


def test_the_world_moves_a_pi_robot_by_the_loop_s_velocities_in_its_heading():
    world = pi_world()
    start = world.positions.copy()
    h = world.headings[0]
    world.advance(0.5)
    world.apply_command(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.004, vy=0.002))
    for k in range(40):  # a fresh command every 0.2 s, as an agent sends (the watchdog never fires)
        world.advance(0.5 + 0.2 * (k + 1))
        world.apply_command(VelocityCommand(robot=1, seq=k + 1, stamp=0.0, vx=0.004, vy=0.002))
    # the command was applied at 0.5 s: latched at tick 101, held since
    first, last = 101, round(8.5 * RATE_HZ)
    _, v = kin.wheel_loop_run(
        kin.WheelLoopState.at_rest(1), np.array([[0.004, 0.002]]), LOOP, first, last - first + 1, NEVER
    )
    body = v[:-1, 0].sum(axis=0) / RATE_HZ  # ticks first .. last - 1 moved it by 8.5 s
    c, s = math.cos(h), math.sin(h)
    expect = start[0] + np.array([c * body[0] - s * body[1], s * body[0] + c * body[1]])
    assert np.allclose(world.positions[0], expect, atol=1e-12)
    assert np.allclose(world.positions[1:], start[1:])  # the others had no command
    assert np.linalg.norm(world.positions[0] - start[0]) == pytest.approx(8.0 * math.hypot(0.004, 0.002), rel=0.15)


def test_the_watchdog_stops_a_pi_robot_whose_commands_stop():
    world = pi_world()
    world.apply_command(VelocityCommand(robot=2, seq=0, stamp=0.0, vx=0.1, vy=0.0))
    world.advance(0.55)  # within the 0.6 s timeout
    assert np.linalg.norm(world.velocities[1]) > 0.05
    world.advance(3.0)
    assert np.all(world.velocities == 0.0)
    parked = world.positions.copy()
    world.advance(5.0)
    assert np.array_equal(world.positions, parked)


def test_pi_world_small_advances_equal_one_big_call_bit_for_bit():
    a, b = pi_world(), pi_world()
    times = np.cumsum(np.random.default_rng(3).uniform(0.001, 0.05, 300))
    times = list(times[times < 6.0]) + [6.0]
    scans_a = []
    for k, t in enumerate(times):
        if k % 7 == 0:
            a.apply_command(VelocityCommand(robot=1 + k % 4, seq=k, stamp=0.0, vx=0.01, vy=-0.005))
        scans_a += a.advance(t)
    # the same commands, applied at the same times, with the world advanced only to them
    scans_b = []
    for k in range(len(times)):
        if k % 7 == 0:
            scans_b += b.advance(times[k - 1] if k else 0.0)
            b.apply_command(VelocityCommand(robot=1 + k % 4, seq=k, stamp=0.0, vx=0.01, vy=-0.005))
    scans_b += b.advance(6.0)
    assert [msgspec.msgpack.encode(s) for s in scans_a] == [msgspec.msgpack.encode(s) for s in scans_b]
    assert a.positions.tobytes() == b.positions.tobytes()


def test_a_pi_base_below_200_hz_is_refused():
    from phalanx.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"world.physics_rate_hz.*at least 200"):
        resolve(ScenarioFile(world=WorldSpec(base="pi", physics_rate_hz=100.0)))
