"""Friction compensation: what the law commands is what a dead-zone base executes, on average."""

from pathlib import Path

import numpy as np
import pytest

from phalanx.agents.actuation import FrictionCompensator
from phalanx.agents.agent import Agent
from phalanx.errors import ScenarioError
from phalanx.scenario import agent_config, load_scenario
from tests.world.kinematics_reference import actuate

B, T = 0.015, 0.2  # the paper's breakaway speed [m/s] and tick period [s]


def drive(comp, commands, periods=None, deadzone=B):
    """Executed and commanded displacement [m] through the world's hard dead-zone, and the
    largest gap between them on the way; command k is held for ``periods[k]`` [s]."""
    commands = np.asarray(commands, dtype=float)
    periods = np.full(len(commands), T) if periods is None else np.asarray(periods)
    x, want, gap, last = np.zeros(2), np.zeros(2), 0.0, 0.0
    for u, dt in zip(commands, periods):
        out = comp.command(u, last)
        x += actuate(out[None, :], 1.0, deadzone)[0] * dt
        want += u * dt
        gap = max(gap, float(np.linalg.norm(want - x)))
        last = dt
    return x, want, gap


def test_fast_commands_pass_through_unchanged():
    comp = FrictionCompensator(B, T)
    for _ in range(3):
        np.testing.assert_array_equal(comp.command(np.array([0.1, -0.05]), T), [0.1, -0.05])


def test_disabled_compensator_is_the_identity():
    comp = FrictionCompensator(0.0, T)
    np.testing.assert_array_equal(comp.command(np.array([0.001, 0.0]), T), [0.001, 0.0])


@pytest.mark.parametrize("speed_mm_s", [0.5, 1.0, 2.0, 2.8, 5.0, 8.0, 14.0])
def test_steady_slow_commands_are_executed_in_full_on_average(speed_mm_s):
    rng = np.random.default_rng(1)
    u = np.array([0.6, -0.8]) * speed_mm_s / 1000
    periods = T * (1 + rng.uniform(-0.05, 0.05, 1500))  # 300 s on a jittered clock
    x, want, gap = drive(FrictionCompensator(B, T), [u] * 1500, periods)
    assert np.dot(x, want) / np.dot(want, want) >= 0.99
    assert np.linalg.norm(x - want) <= 0.6 * B * T  # the residual stays bounded, not a share
    assert gap <= 0.6 * B * T


def test_every_pulse_is_at_least_the_breakaway_speed():
    comp = FrictionCompensator(B, T)
    outs = [comp.command(np.array([0.004, 0.001]), T) for _ in range(100)]
    speeds = np.array([np.linalg.norm(o) for o in outs])
    assert np.all((speeds == 0) | (speeds >= B))
    assert 20 <= np.count_nonzero(speeds) <= 35  # 4.1 mm/s of 15 mm/s pulses: about 27 %


def test_zero_mean_noise_gives_zero_mean_motion():
    rng = np.random.default_rng(0)
    moved = []
    for _ in range(40):
        noise = rng.normal(scale=0.0015, size=(1500, 2))
        x, want, gap = drive(FrictionCompensator(B, T), noise)
        # the compensator is odd: the mirrored noise moves the base exactly the other way
        xm, _, _ = drive(FrictionCompensator(B, T), -noise)
        np.testing.assert_allclose(xm, -x, atol=1e-12)
        assert gap <= 0.6 * B * T  # executed = commanded, as on a base without friction
        moved.append(x)
    moved = np.array(moved)
    assert np.linalg.norm(moved.mean(axis=0)) < 3 * moved.std() / np.sqrt(len(moved))


@pytest.mark.parametrize(
    "bad",
    [
        dict(breakaway_m_s=-1.0, period_s=0.2),
        dict(breakaway_m_s=0.01, period_s=0.0),
        dict(breakaway_m_s=float("nan"), period_s=0.2),
    ],
)
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        FrictionCompensator(**bad)


EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper_static_uncalibrated.toml"


@pytest.mark.parametrize(
    "overrides, perception, breakaway",
    [
        ([], "robust", 0.015),  # the platform's own breakaway speed
        (["world.friction_deadzone_m_s=0"], "robust", 0.0),  # a base without friction: nothing to do
        (["agent.profile='paper'"], "paper", 0.0),
        (["agent.profile='paper'", "agent.friction_compensation_m_s=0.01"], "paper", 0.01),
        (["agent.perception='paper'"], "paper", 0.015),
    ],
)
def test_the_profile_sets_what_each_robot_is_told(overrides, perception, breakaway):
    scn = load_scenario(EXAMPLE, overrides)
    for r in scn.robots:
        cfg = agent_config(scn, r.id)
        assert (cfg.perception, cfg.friction_compensation_m_s) == (perception, breakaway)
        agent = Agent(cfg)
        assert agent.perception.mode == perception and agent.actuation.breakaway_m_s == breakaway


def test_a_negative_breakaway_speed_is_refused_naming_the_field():
    with pytest.raises(ScenarioError, match="agent.friction_compensation_m_s"):
        load_scenario(EXAMPLE, ["agent.friction_compensation_m_s=-0.01"])
