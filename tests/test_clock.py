"""The processes' own clocks: offset and skew, jittery tick schedules, simulated and wall clocks."""

import math

import numpy as np
import pytest

from phalanx.agents.clock import TickSchedule
from phalanx.clock import ClockModel, SimClock, SimTimebase, WallClock
from tests.agents import synthetic as S


def test_local_and_world_time_invert_each_other():
    clock = ClockModel(offset_s=36000.0, skew=0.03)
    for world in (0.0, 1.5, 1234.5678):
        local = clock.local(world)
        assert local == pytest.approx(36000.0 + 1.03 * world, rel=1e-15)
        assert clock.base(local) == pytest.approx(world, abs=1e-9)
    assert clock.local_duration(10.0) == pytest.approx(10.3)
    assert clock.base_duration(10.3) == pytest.approx(10.0)


@pytest.mark.parametrize("skew", [-1.0, -2.0, float("nan")])
def test_a_clock_that_does_not_run_forward_is_refused(skew):
    with pytest.raises(ValueError, match="skew"):
        ClockModel(0.0, skew)


def test_two_agents_with_different_clocks_disagree_about_the_same_instant():
    a = ClockModel(offset_s=100.0, skew=0.02)
    b = ClockModel(offset_s=-7.5, skew=-0.01)
    world = 42.0
    assert a.local(world) - b.local(world) == pytest.approx(107.5 + 0.03 * world)
    # "tick at local time 150" happens at different world times on each robot
    assert a.base(150.0) != pytest.approx(b.base(150.0), abs=1.0)
    # and a 0.2 s period on each robot's clock lasts differently long in world time
    assert a.base_duration(0.2) < 0.2 < b.base_duration(0.2)


def test_the_tick_schedule_without_jitter_is_period_and_phase():
    sched = TickSchedule(rate_hz=5.0, jitter_s=0.0, phase_s=0.07, start_s=10.0)
    ticks = [sched.next() for _ in range(5)]
    np.testing.assert_allclose(ticks, [10.07, 10.27, 10.47, 10.67, 10.87], atol=1e-9)


def test_jitter_scatters_ticks_about_their_nominal_times_and_never_reorders_them():
    rng = np.random.default_rng(1)
    sched = TickSchedule(rate_hz=5.0, jitter_s=0.01, phase_s=0.0, rng=rng)
    ticks = np.array([sched.next() for _ in range(4000)])
    offsets = ticks - 0.2 * np.arange(4000)
    assert np.std(offsets) == pytest.approx(0.01, rel=0.1)
    assert abs(np.mean(offsets)) < 1e-3  # jitter does not accumulate
    # a jitter as large as the period is clipped: the order survives
    wild = TickSchedule(rate_hz=5.0, jitter_s=0.2, phase_s=0.0, rng=np.random.default_rng(2))
    wild_ticks = np.array([wild.next() for _ in range(4000)])
    assert np.all(np.diff(wild_ticks) > 0)
    assert np.max(np.abs(wild_ticks - 0.2 * np.arange(4000))) <= 0.09 + 1e-12


def test_a_schedule_is_reproducible_from_its_generator():
    a = TickSchedule(5.0, 0.01, 0.03, np.random.default_rng(9))
    b = TickSchedule(5.0, 0.01, 0.03, np.random.default_rng(9))
    assert [a.next() for _ in range(20)] == [b.next() for _ in range(20)]


def test_the_schedule_of_an_agent_comes_from_its_config():
    cfg = S.config()
    sched = TickSchedule.for_agent(cfg, start_s=3.0)
    assert sched.rate_hz == cfg.rate_hz
    assert sched.next() == pytest.approx(3.0)


def test_a_jittery_schedule_needs_a_generator_and_sane_numbers():
    with pytest.raises(ValueError, match="rng"):
        TickSchedule(5.0, 0.01, 0.0)
    with pytest.raises(ValueError, match="rate_hz"):
        TickSchedule(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="jitter_s"):
        TickSchedule(5.0, -1.0, 0.0)


def test_the_simulated_clock_reads_local_time_and_sleeps_by_moving_the_shared_timebase():
    timebase = SimTimebase()
    clock = SimClock(timebase, offset_s=50.0, skew=0.25)
    other = SimClock(timebase, offset_s=-3.0, skew=0.0)
    timebase.t = 4.0
    assert clock.now() == pytest.approx(55.0)
    assert clock.sleep_until(60.0)
    assert timebase.now() == pytest.approx(8.0)
    assert other.now() == pytest.approx(5.0)  # every clock on the timebase moved with it
    clock.sleep_until(51.0)  # in the past: time does not go back
    assert timebase.now() == pytest.approx(8.0)
    assert clock.base_time(clock.now()) == pytest.approx(8.0)


class FakeMonotonic:
    def __init__(self, t=1000.0):
        self.t = t
        self.slept = []

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.slept.append(dt)
        self.t += dt


def test_the_wall_clock_is_offset_and_skewed_monotonic_time():
    mono = FakeMonotonic()
    clock = WallClock(offset_s=7.0, skew=0.5, monotonic=mono, sleep=mono.sleep)
    assert clock.now() == pytest.approx(7.0)
    mono.t += 2.0
    assert clock.now() == pytest.approx(10.0)
    # 1.5 s of local time is 1 s of wall time on a clock running 50 % fast
    assert clock.sleep_until(11.5)
    assert mono.slept == [pytest.approx(1.0)]
    assert clock.now() == pytest.approx(11.5)


def test_the_wall_clock_returns_at_once_when_late_and_bounds_long_sleeps():
    mono = FakeMonotonic()
    clock = WallClock(offset_s=0.0, skew=0.0, monotonic=mono, sleep=mono.sleep)
    mono.t += 5.0
    assert clock.sleep_until(4.0)
    assert mono.slept == []
    assert clock.sleep_until(100.0, max_sleep_s=0.5) is False
    assert mono.slept == [0.5]
    assert math.isclose(clock.now(), 5.5)


def test_the_real_wall_clock_advances():
    clock = WallClock(offset_s=36000.0, skew=0.0)
    t0 = clock.now()
    assert 36000.0 <= t0 < 36001.0
    assert clock.sleep_until(t0 + 0.002)
    assert clock.now() >= t0 + 0.002
