"""Friction compensation: what the law commands is what a dead-zone base executes, on average."""

import math
from pathlib import Path

import numpy as np
import pytest

from phalanx.agents.actuation import Drive, FrictionCompensator
from phalanx.agents.agent import Agent
from phalanx.errors import ScenarioError
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.load import load_scenario
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import ScenarioFile
from phalanx.wire.messages import VelocityCommand
from phalanx.world.kinematics import tick_at_or_before
from phalanx.world.model import World
from tests.world.kinematics_reference import actuate, body_to_world, latch_tick

B, T = 0.015, 0.2  # the paper's breakaway speed [m/s] and tick period [s]
M = 0.02  # the default shortest pulse [s]
RATE = 100.0  # the world's default physics rate [Hz]


def drive(comp, commands, periods=None, deadzone=B, rate=RATE, phase=0.00123):
    """Executed and commanded displacement [m] through a base that latches commands on a grid of
    physics ticks at ``rate`` [Hz] (the world's rule: at the first tick strictly after the
    command; a later command before that tick replaces it) with the hard dead-zone, and the
    largest gap between them at the agent's ticks. Command k is computed at agent time ``t_k``
    (the first at ``phase`` [s]) and held for ``periods[k]`` [s], or, a pulse, sent from its
    delay (a stop before) until its stop."""
    commands = np.asarray(commands, dtype=float)
    periods = np.full(len(commands), T) if periods is None else np.asarray(periods)
    events, want, wants, t, last = [], np.zeros(2), [], phase, 0.0
    for u, dt in zip(commands, periods):
        d = comp.command(u, last)
        if d.delay_s > 0.0:
            events.append((t, np.zeros(2)))
        if d.delay_s < dt:
            events.append((t + d.delay_s, d.velocity))
        if d.delay_s + d.duration_s < dt:
            events.append((t + d.delay_s + d.duration_s, np.zeros(2)))
        want = want + u * dt
        t += dt
        wants.append((t, want))
        last = dt
    latched: dict[int, np.ndarray] = {}
    for te, v in events:  # the newest command before a tick is the one latched there
        latched[latch_tick(te, rate)] = actuate(v[None, :], 1.0, deadzone)[0]
    ticks = np.array(sorted(latched))
    vel = np.array([latched[k] for k in ticks])
    # position at each latch tick: the sum of the segments before it
    at_tick = np.vstack([np.zeros(2), np.cumsum(vel[:-1] * (np.diff(ticks) / rate)[:, None], axis=0)])
    x, gap = np.zeros(2), 0.0
    for tw, w in wants:  # executed displacement at each agent tick time
        k_end = tick_at_or_before(tw, rate)
        j = int(np.searchsorted(ticks, k_end, side="left")) - 1
        x = np.zeros(2) if j < 0 else at_tick[j] + vel[j] * (k_end - ticks[j]) / rate
        gap = max(gap, float(np.linalg.norm(w - x)))
    return x, want, gap


def test_fast_commands_pass_through_unchanged():
    comp = FrictionCompensator(B, T, M)
    for _ in range(3):
        d = comp.command(np.array([0.1, -0.05]), T)
        np.testing.assert_array_equal(d.velocity, [0.1, -0.05])
        assert d.duration_s == math.inf


def test_disabled_compensator_is_the_identity():
    comp = FrictionCompensator(0.0, T, M)
    d = comp.command(np.array([0.001, 0.0]), T)
    np.testing.assert_array_equal(d.velocity, [0.001, 0.0])
    assert d.duration_s == math.inf


# The compensator's own books are exact: what it sent and what the law asked for differ by less
# than b M / 2. A base latching on physics ticks rounds each pulse's start and stop to its grid
# (the agent does not know it), which adds to each pulse a zero-mean error of at most one tick
# at b, standard deviation b / (rate sqrt 6) for start and stop at independent phases: over n
# pulses a random walk, which the control law corrects in closed loop as any disturbance.
def grid_walk_bound(n_pulses: int) -> float:
    return B * M / 2 + 4 * math.sqrt(n_pulses) * B / (RATE * math.sqrt(6)) + B / RATE


def dither(on: bool) -> np.random.Generator | None:
    return np.random.default_rng(7) if on else None


@pytest.mark.parametrize("dithered", [False, True])
@pytest.mark.parametrize("speed_mm_s", [0.5, 1.0, 2.0, 2.8, 5.0, 8.0, 14.0])
def test_steady_slow_commands_are_executed_in_full_on_average(speed_mm_s, dithered):
    rng = np.random.default_rng(1)
    u = np.array([0.6, -0.8]) * speed_mm_s / 1000
    periods = T * (1 + rng.uniform(-0.05, 0.05, 1500))  # 300 s on a jittered clock
    comp = FrictionCompensator(B, T, M, dither(dithered))
    x, want, gap = drive(comp, [u] * 1500, periods)
    assert np.dot(x, want) / np.dot(want, want) >= 0.99
    assert np.linalg.norm(comp.owed) <= B * M / 2 + 1e-12  # the books: bounded, not a share
    assert gap <= grid_walk_bound(1500)


def test_a_slow_command_is_a_pulse_at_the_breakaway_speed_as_long_as_its_displacement():
    comp = FrictionCompensator(B, T, M)
    u = np.array([0.004, 0.001])
    drives = [comp.command(u, T) for _ in range(100)]
    speeds = np.array([np.linalg.norm(d.velocity) for d in drives])
    durations = np.array([d.duration_s for d in drives])
    assert np.all(speeds >= B) and np.all(speeds <= B * 1.001)
    # each pulse pays one tick of the command: |u| T / b seconds (54.97 ms), no more, no less
    np.testing.assert_allclose(durations, np.linalg.norm(u) * T / speeds, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(comp.owed), 0.0, atol=1e-15)


def test_a_command_worth_less_than_the_shortest_pulse_is_pulsed_sigma_delta():
    comp = FrictionCompensator(B, T, M)
    u = np.array([0.0003, 0.0])  # 0.3 mm/s: 0.06 mm a tick, a 20 ms pulse (0.3 mm) every fifth tick
    drives = [comp.command(u, T) for _ in range(500)]
    pulses = [d for d in drives if np.any(d.velocity)]
    assert all(d.duration_s == M for d in pulses)
    assert len(pulses) == pytest.approx(100, abs=1)
    assert np.linalg.norm(comp.owed) <= B * M / 2 + 1e-12


def test_whole_tick_pulses_when_the_shortest_pulse_is_a_tick():
    comp = FrictionCompensator(B, T, min_pulse_s=T)
    drives = [comp.command(np.array([0.004, 0.001]), T) for _ in range(100)]
    speeds = np.array([np.linalg.norm(d.velocity) for d in drives])
    assert all(d.duration_s == math.inf for d in drives)
    assert np.all((speeds == 0) | (speeds >= B))
    assert 20 <= np.count_nonzero(speeds) <= 35  # 4.1 mm/s of 15 mm/s pulses: about 27 %


def test_a_tick_before_the_pulse_ends_cuts_it_short_and_the_booking_knows():
    comp = FrictionCompensator(B, T, M)
    u = np.array([0.006, 0.0])
    first = comp.command(u, T)
    assert first.duration_s == pytest.approx(0.006 * T / np.linalg.norm(first.velocity))  # 80 ms
    comp.command(u, 0.05)  # the next tick 50 ms later: 30 ms of the pulse were never sent
    sent = first.velocity * 0.05
    np.testing.assert_allclose(comp.owed, u * 0.05 - sent, atol=1e-15)


def test_a_drive_commands_its_velocity_from_its_delay_for_its_duration():
    d = Drive(np.array([0.015, 0.0]), 0.05, 0.1)
    for dt, moved in [(0.05, 0.0), (0.1, 0.0), (0.12, 0.02), (0.15, 0.05), (0.2, 0.05), (-1.0, 0.0)]:
        np.testing.assert_allclose(d.displacement(dt), [0.015 * moved, 0.0], atol=1e-15)
    np.testing.assert_allclose(d.mean_velocity(0.2), [0.015 * 0.05 / 0.2, 0.0])
    held = Drive(np.array([0.1, 0.2]))
    np.testing.assert_array_equal(held.mean_velocity(0.2), [0.1, 0.2])
    np.testing.assert_allclose(held.displacement(0.2), [0.02, 0.04])


def test_a_dithered_pulse_starts_at_a_random_delay_and_ends_within_the_tick():
    comp = FrictionCompensator(B, T, M, np.random.default_rng(3))
    drives = [comp.command(np.array([0.004, 0.001]), T) for _ in range(400)]
    delays = np.array([d.delay_s for d in drives])
    durations = np.array([d.duration_s for d in drives])
    assert np.all(delays >= 0.0) and np.all(delays + durations <= T + 1e-12)
    spread = T - durations.mean()  # uniform over [0, T - tau]: mean half of it, every part of it
    assert delays.mean() == pytest.approx(spread / 2, rel=0.1)
    assert delays.min() < 0.1 * spread and delays.max() > 0.9 * spread
    np.testing.assert_allclose(np.linalg.norm(comp.owed), 0.0, atol=1e-15)  # the books as before
    # whole-tick drives are never delayed
    assert comp.command(np.array([0.03, 0.0]), T).delay_s == 0.0
    whole = FrictionCompensator(B, T, T, np.random.default_rng(3))
    assert all(whole.command(np.array([0.004, 0.0]), T).delay_s == 0.0 for _ in range(20))


def test_the_dither_is_the_same_for_the_same_seed():
    def delays(seed):
        comp = FrictionCompensator(B, T, M, np.random.default_rng(seed))
        return [comp.command(np.array([0.004, 0.001]), T).delay_s for _ in range(50)]

    assert delays(5) == delays(5) and delays(5) != delays(6)


def test_a_tick_before_a_delayed_pulse_starts_or_ends_books_what_was_sent():
    u = np.array([0.006, 0.0])
    comp = FrictionCompensator(B, T, M, np.random.default_rng(0))
    first = comp.command(u, T)
    assert 0.0 < first.delay_s < T - first.duration_s
    early = first.delay_s / 2
    comp.command(u, early)  # the next tick before the pulse started: nothing was sent
    np.testing.assert_allclose(comp.owed, u * early, atol=1e-15)
    comp = FrictionCompensator(B, T, M, np.random.default_rng(0))
    first = comp.command(u, T)
    inside = first.delay_s + first.duration_s / 3
    comp.command(u, inside)  # inside the pulse: a third of it was sent
    np.testing.assert_allclose(comp.owed, u * inside - first.velocity * first.duration_s / 3, atol=1e-15)


def test_a_pulse_through_the_world_moves_the_robot_by_its_length_to_a_physics_tick():
    """The displacement of one PWM pulse through the world's own latching and dead-zone."""
    scn = resolve(ScenarioFile(sensor="ideal"))
    rate = scn.world.physics_rate_hz
    rng = np.random.default_rng(3)
    errors = []
    for _ in range(40):
        world = World(scn, np.random.default_rng(0))
        t0 = 1.0 + rng.uniform(0, 1 / rate)
        world.advance(t0)
        start = world.positions[0].copy()
        comp = FrictionCompensator(scn.world.friction_deadzone_m_s, T, M)
        d = comp.command(np.array([0.0, rng.uniform(0.002, 0.014)]), 0.0)
        assert d.duration_s < T
        world.apply_command(
            VelocityCommand(robot=1, seq=0, stamp=0.0, vx=float(d.velocity[0]), vy=float(d.velocity[1]))
        )
        world.advance(t0 + d.duration_s)
        world.apply_command(VelocityCommand(robot=1, seq=1, stamp=0.0, vx=0.0, vy=0.0))
        world.advance(t0 + 1.0)
        moved = world.positions[0] - start
        # independently: the pulse runs from the tick after its start to the tick after its stop
        ticks = latch_tick(t0 + d.duration_s, rate) - latch_tick(t0, rate)
        heading = scn.robots[0].heading_rad
        expect = body_to_world(d.velocity[None, :], [heading])[0] * ticks / rate
        np.testing.assert_allclose(moved, expect, atol=1e-9)
        errors.append(np.linalg.norm(moved) - np.linalg.norm(d.velocity) * d.duration_s)
    errors = np.array(errors)
    assert np.abs(errors).max() <= B * 1.001 / rate  # at most one physics tick at the breakaway speed
    assert abs(errors.mean()) < 0.3 * B / rate  # and about zero on average over the tick's phase


@pytest.mark.slow
@pytest.mark.parametrize("dithered", [False, True])
def test_zero_mean_noise_gives_zero_mean_motion(dithered):
    rng = np.random.default_rng(0)
    moved = []
    for _ in range(40):
        noise = rng.normal(scale=0.0015, size=(1500, 2))
        x, want, gap = drive(FrictionCompensator(B, T, M, dither(dithered)), noise)
        # the compensator is odd: the mirrored noise moves the base exactly the other way
        xm, _, _ = drive(FrictionCompensator(B, T, M, dither(dithered)), -noise)
        np.testing.assert_allclose(xm, -x, atol=1e-12)
        assert gap <= grid_walk_bound(1500)  # executed = commanded, as on a base without friction
        moved.append(x)
    moved = np.array(moved)
    assert np.linalg.norm(moved.mean(axis=0)) < 3 * moved.std() / np.sqrt(len(moved))


@pytest.mark.parametrize(
    "bad",
    [
        dict(breakaway_m_s=-1.0, period_s=0.2),
        dict(breakaway_m_s=0.01, period_s=0.0),
        dict(breakaway_m_s=float("nan"), period_s=0.2),
        dict(breakaway_m_s=0.01, period_s=0.2, min_pulse_s=-0.01),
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
    scn = load_scenario(EXAMPLE, ["world.base='deadzone'", *overrides])  # the compensator is the deadzone base's
    for r in scn.robots:
        cfg = agent_config(scn, r.id)
        assert (cfg.perception, cfg.friction_compensation_m_s) == (perception, breakaway)
        agent = Agent(cfg)
        assert agent.perception.mode == perception and agent.actuation.breakaway_m_s == breakaway


def test_a_negative_breakaway_speed_is_refused_naming_the_field():
    with pytest.raises(ScenarioError, match="agent.friction_compensation_m_s"):
        load_scenario(EXAMPLE, ["agent.friction_compensation_m_s=-0.01"])
