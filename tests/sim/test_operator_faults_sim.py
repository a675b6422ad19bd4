"""Operator commands under faults, in the LIDAR lock-step sim (the same loops as ``up``).

- the dead-man: the keeper stops republishing (killed) while the square translates; every robot's
  lease lapses and the formation stops and holds its shape; the lapse is latched (the old
  command republished moves nothing, a newer one does);
- the limits: the maximum permitted commands (translate and turn at once, then scale over the
  whole range) hold the shape within 3 cm;
- absurd but finite values forged on ``op/K`` (sigma 3.4e38, scale 1.79e308, seq 2**53 - 1)
  are clamped by every robot: no robot moves faster than the limits permit, mu-hat stays
  finite, and a later stop brings the shape back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.core.motion import scale_ramp
from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import SEQ_MODULUS, OperatorCommand, pack_f32
from tests.sim.harness import SimFleet

TICK_S = 0.2  # the paper's 5 Hz
BASE_STOP_S = 1.0  # the examples' PI base stops from 10 cm/s within this [s] (0.3 s did for the dead-zone base)


def _settled_fleet(overrides: list[str]) -> SimFleet:
    f = SimFleet(load_scenario("paper_static_calibrated", overrides))
    f.run_until(10.0)  # settled: the calibrated square settles in under 5 s
    assert f.shape_error() < 0.015
    return f


@pytest.fixture()
def fleet():
    return _settled_fleet([])


@pytest.fixture()
def deadzone_fleet():
    """On the open-loop base: the forged commands scatter the square by about 1.2 m, and how it
    re-forms from that depends on how perception re-associates the neighbours, which on the PI
    base (a lagging base) took longer than this test waits for some command timings."""
    return _settled_fleet(["world.base='deadzone'"])


def test_the_formation_stops_within_the_lease_when_the_keeper_dies(fleet):
    lease = fleet.scenario.agent.operator_lease_s
    fleet.send(ShapeMotion().translated(0.1, 0.0))
    fleet.run_until(20.0)
    assert fleet.speeds().min() > 0.08  # translating
    fleet.keeper_alive = False  # the keeper's last republish was at or before 20 s
    t_dead = fleet.t
    centroid = []
    while fleet.t < t_dead + lease + 6.0:
        fleet.run_until(fleet.t + 0.05)
        centroid.append((fleet.t, fleet.world.velocities.mean(axis=0)))
    t = np.array([c[0] for c in centroid])
    v = np.linalg.norm([c[1] for c in centroid], axis=1)
    # still moving until the lease lapses ...
    assert v[t < t_dead + lease - 0.1].min() > 0.08
    # ... and stopped one tick after it (plus the world applying it, and the PI base's wheel-speed
    # loop bringing 10 cm/s to rest: its slowest pole is at 5/s): the centroid is at rest
    after = t > t_dead + lease + TICK_S + BASE_STOP_S
    assert v[after].max() < 0.01, v[after].max()
    assert all(tel.operator_state == "lapsed" for tel in fleet.telemetry.values())
    assert fleet.shape_error() < 0.015  # the shape is held


def test_a_lapse_is_latched_the_old_command_republished_moves_nothing_and_a_newer_one_does(fleet):
    fleet.send(ShapeMotion().translated(0.1, 0.0))
    fleet.keeper_alive = False
    fleet.run_until(15.0)
    assert fleet.speeds().max() < 0.03
    in_force = fleet.telemetry[1].operator_seq
    fleet.keeper_alive = True  # the keeper republishes the old command (same seq), nobody at the controls
    fleet.run_until(20.0)
    assert fleet.speeds().max() < 0.03
    assert all(tel.operator_state == "lapsed" and tel.operator_seq == in_force for tel in fleet.telemetry.values())
    seq = fleet.send(ShapeMotion().translated(0.1, 0.0))  # an operator's new command (a newer seq)
    fleet.run_until(25.0)
    assert np.linalg.norm(fleet.world.velocities.mean(axis=0)) == pytest.approx(0.1, abs=0.01)
    assert all(tel.operator_state == "active" and tel.operator_seq == seq for tel in fleet.telemetry.values())


def test_the_maximum_permitted_commands_hold_the_shape_within_3_cm(fleet):
    lim = fleet.scenario.limits
    worst = {}

    def segment(name: str, motion: ShapeMotion, seconds: float, scale_of) -> None:
        fleet.send(motion)
        t0 = fleet.t
        samples = fleet.run_sampling(t0 + seconds, 0.1, scale_of)
        worst[name] = max(e for t, e, _ in samples if t > t0 + 3.0)  # 3 s after each change

    full = ShapeMotion().translated(lim.max_speed_m_s, 0.0).rotated(math.radians(lim.max_rotation_deg_s))
    segment("translate+rotate", full, 15.0, lambda t: 1.0)
    segment("stop", ShapeMotion(), 5.0, lambda t: 1.0)

    def ramp(s0, target):
        t0 = fleet.t
        return lambda t: scale_ramp(s0, target, lim.max_scale_rate, t - t0)[0]

    up = (lim.max_scale - 1.0) / lim.max_scale_rate
    segment("scale up", ShapeMotion().scaling(1.0, lim.max_scale, up), up + 5.0, ramp(1.0, lim.max_scale))
    down = (lim.max_scale - lim.min_scale) / lim.max_scale_rate
    segment(
        "scale down",
        ShapeMotion(scale=lim.max_scale, scale_target=lim.max_scale).scaling(lim.max_scale, lim.min_scale, down),
        down + 5.0,
        ramp(lim.max_scale, lim.min_scale),
    )
    print({k: f"{v * 1000:.1f} mm" for k, v in worst.items()})
    assert max(worst.values()) < 0.03, worst
    assert all(all(tel.tracked) for tel in fleet.telemetry.values())


def _forged(fleet, robot: int, seq: int, sigma: float, scale: float) -> bytes:
    nbrs = fleet.keeper.model.neighbors(robot)
    k = len(nbrs)
    return encode(
        OperatorCommand(
            robot=robot,
            seq=seq,
            neighbors=nbrs,
            sigma_translation=pack_f32([sigma] * k),
            sigma_rotation=pack_f32([sigma] * k),
            sigma_scaling=pack_f32([sigma] * k),
            scale=scale,
            scale_target=scale,
            scale_rate=1e300,
            label="forged",
        )
    )


def test_absurd_finite_commands_are_clamped_by_every_robot_and_stop_brings_the_shape_back(deadzone_fleet):
    fleet = deadzone_fleet
    lim = fleet.scenario.limits
    f32_max = float(np.finfo(np.float32).max)  # 3.4e38
    in_force = fleet.telemetry[1].operator_seq
    # 2**53 - 1 is older than the seq in force (serial arithmetic): ignored, nothing locks
    for r in fleet.scenario.robots:
        fleet.bus.publish(keys.op(fleet.scenario.fleet, r.id), _forged(fleet, r.id, SEQ_MODULUS - 1, f32_max, 1.79e308))
    fleet.run_until(fleet.t + 0.5)
    assert all(tel.operator_seq == in_force for tel in fleet.telemetry.values())
    # the farthest seq that is still newer, twice (near the top of the range): taken, and clamped
    half = SEQ_MODULUS // 2
    for planted in ((in_force + half - 1) % SEQ_MODULUS, (in_force + 2 * (half - 1)) % SEQ_MODULUS):
        for r in fleet.scenario.robots:
            fleet.bus.publish(keys.op(fleet.scenario.fleet, r.id), _forged(fleet, r.id, planted, f32_max, 1.79e308))
        fleet.run_until(fleet.t + 0.3)
    samples = fleet.run_sampling(fleet.t + 1.5, 0.1)
    # every robot took it, cut down: no robot faster than the fastest the limits permit
    bound = max(a.agent.config.max_motion_m_s for a in fleet.agents)
    assert all(tel.operator_seq == planted and tel.operator_clamped >= 1 for tel in fleet.telemetry.values()), [
        (t.operator_seq, t.operator_clamped, t.operator_refused) for t in fleet.telemetry.values()
    ]
    # |u| <= |sum sigma zhat| (clamped) + kappa |sum e zhat| <= bound + kappa sqrt(3) max|e| (3 neighbours at most)
    worst_e = max(e for _, e, _ in samples)
    assert max(s for _, _, s in samples) <= bound + math.sqrt(3) * fleet.scenario.gains.kappa * worst_e + 0.03
    for a in fleet.agents:
        assert np.isfinite(a.agent.controller.muhat).all()
        assert lim.min_scale <= a.agent.controller.scale_at(a.clock.now())[0] <= lim.max_scale
    # the operator's next command is newer than the planted one (past the wrap) and is taken
    seq = fleet.send(ShapeMotion(scale=1.0, scale_target=1.0).stopped())
    assert seq < planted  # past the wrap
    fleet.run_until(fleet.t + 30.0)
    assert all(tel.operator_seq == seq for tel in fleet.telemetry.values())
    assert fleet.shape_error() < 0.02
    for a in fleet.agents:
        assert np.isfinite(a.agent.controller.muhat).all()


def test_stop_brings_the_formation_back_after_a_robot_is_teleported():
    """Robot 3 kicked 54 cm away (beyond every gate): its neighbours lose it, and perception
    re-acquires it around its last position; the shape is back within 2 cm."""
    f = SimFleet(load_scenario("paper_static_calibrated"))
    f.run_until(10.0)
    f.world.teleport(3, f.world.positions[2] + np.array([0.45, -0.3]))  # far outside every gate
    f.run_until(13.0)
    assert any(not all(tel.tracked) for tel in f.telemetry.values())  # lost
    f.run_until(15.0)
    f.send(ShapeMotion())
    t_stop = f.t
    samples = f.run_sampling(t_stop + 30.0, 0.5)
    print(f"teleport: final {samples[-1][1] * 1000:.1f} mm")
    assert samples[-1][1] < 0.02
    assert all(all(tel.tracked) for tel in f.telemetry.values())


def _fast_translation_then_stop(overrides: list[str]) -> tuple[bool, float, SimFleet]:
    """0.4 m/s for 3 s, then a stop; ``(any track lost, worst shape error [m], fleet)`` over 30 s."""
    f = SimFleet(load_scenario("paper_static_calibrated", ["limits.max_speed_m_s=1", *overrides]))
    f.run_until(10.0)
    f.send(ShapeMotion().translated(0.4, 0.0))
    f.run_until(13.0)
    f.send(ShapeMotion())
    t_stop = f.t
    lost, worst = False, 0.0
    while f.t < t_stop + 30.0:
        f.run_until(f.t + 0.2)
        lost |= any(not all(tel.tracked) for tel in f.telemetry.values())
        worst = max(worst, f.shape_error())
    print(f"after stop: worst {worst * 1000:.0f} mm, final {f.shape_error() * 1000:.1f} mm, lost {lost}")
    return lost, worst, f


def test_stop_brings_the_formation_back_after_a_translation_beyond_the_limits():
    """Limits overridden, the robots' ramp and shape-first guard too (``max_accel_m_s2`` 100: a
    step; ``shape_first_error_m`` 1 m: the motion followed however far the shape is off): 0.4 m/s
    for 3 s and an abrupt stop break the square (tracks lost to the formation's own motion,
    several centimetres); perception re-acquires and the shape is back within 2 cm within 30 s.
    With the robots' defaults (a ramp at 0.5 m/s^2, the shape first) it is back too (measured on
    the PI base: worst 122 mm with them, 111 mm without; on the plain base before it, 62 mm against
    322 mm: the ramp spares this stop less once the wheels' own loop smooths it). (Measured before the ramp and the guard: from 1 m/s, or 0.3 m/s
    while turning 30 deg/s, some robots re-acquired the wrong neighbour and the square settled
    0.4-0.9 m off: not recovered.)"""
    lost, worst, f = _fast_translation_then_stop(["limits.max_accel_m_s2=100", "limits.shape_first_error_m=1"])
    assert lost and worst > 0.05
    assert f.shape_error() < 0.02
    assert all(all(tel.tracked) for tel in f.telemetry.values())
    _, _, g = _fast_translation_then_stop([])
    assert g.shape_error() < 0.02
    assert all(all(tel.tracked) for tel in g.telemetry.values())
