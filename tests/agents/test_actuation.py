"""Friction compensation: slow commands are executed on average, noise is not."""

import numpy as np
import pytest

from phalanx.agents.actuation import FrictionCompensator
from tests.world.kinematics_reference import actuate


def drive(comp, commands, dt=0.2, deadzone=0.015):
    """Integrate what the world's base (hard dead-zone) makes of the compensated commands [m]."""
    x = np.zeros(2)
    for u in commands:
        out = comp.command(np.asarray(u, dtype=float), dt)
        x = x + actuate(out[None, :], 1.0, deadzone)[0] * dt
    return x


def test_fast_commands_pass_through_unchanged():
    comp = FrictionCompensator(0.015, 0.2)
    np.testing.assert_array_equal(comp.command(np.array([0.1, -0.05]), 0.2), [0.1, -0.05])


def test_disabled_compensator_is_the_identity():
    comp = FrictionCompensator(0.0, 0.2)
    np.testing.assert_array_equal(comp.command(np.array([0.001, 0.0]), 0.2), [0.001, 0.0])


def test_a_slow_steady_command_is_tracked_on_average():
    comp = FrictionCompensator(0.015, 0.2, leak_s=5.0)
    u = np.array([0.005, 0.002])  # well under the breakaway speed
    x = drive(comp, [u] * 500)  # 100 s
    # a plain base would not move at all; the compensated one makes most of the distance
    assert np.linalg.norm(x) > 0.7 * np.linalg.norm(u) * 100
    assert np.dot(x, u) / (np.linalg.norm(x) * np.linalg.norm(u)) > 0.999


def test_every_pulse_is_at_least_the_breakaway_speed():
    comp = FrictionCompensator(0.015, 0.2)
    outs = [comp.command(np.array([0.004, 0.0]), 0.2) for _ in range(100)]
    speeds = np.array([np.linalg.norm(o) for o in outs])
    assert np.all((speeds == 0) | (speeds >= 0.015 - 1e-12))
    assert np.any(speeds > 0)


def test_zero_mean_noise_mostly_leaks_away():
    rng = np.random.default_rng(0)
    comp = FrictionCompensator(0.015, 0.2, leak_s=5.0)
    noise = rng.normal(scale=0.0015, size=(3000, 2))  # 1.5 mm/s per axis, 10 minutes
    pulses = sum(np.linalg.norm(comp.command(n, 0.2)) > 0 for n in noise)
    assert pulses < 0.01 * len(noise)
    x = drive(FrictionCompensator(0.015, 0.2, leak_s=5.0), noise)
    assert np.linalg.norm(x) < 0.01


def test_below_the_leak_floor_nothing_moves():
    comp = FrictionCompensator(0.015, 0.2, leak_s=5.0)
    floor = 0.015 * 0.2 / 5.0
    x = drive(comp, [np.array([0.9 * floor, 0.0])] * 1000)
    assert np.linalg.norm(x) == 0.0


@pytest.mark.parametrize("bad", [dict(breakaway_m_s=-1.0, period_s=0.2), dict(breakaway_m_s=0.01, period_s=0.0)])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        FrictionCompensator(**bad)
