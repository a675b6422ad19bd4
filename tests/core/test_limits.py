"""The one Limits object: what it refuses, what it clamps to, and that the two agree."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phalanx.core.limits import Limits, MotionValues
from phalanx.errors import LimitError
from phalanx.scenario.limits import LimitsSpec

LIM = Limits()
finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False)
positive = st.floats(min_value=1e-300, max_value=1e300, allow_nan=False)
motions = st.builds(MotionValues, finite, finite, finite, positive, positive, finite)


def test_the_defaults_are_the_scenarios_and_of_reads_a_spec():
    assert Limits.of(LimitsSpec()) == LIM
    assert Limits.of(LimitsSpec(max_speed_m_s=0.3)).max_speed_m_s == 0.3
    assert Limits.of(LIM) is LIM


@pytest.mark.parametrize(
    "motion, quantity, words",
    [
        (
            MotionValues(0.12, 0.12, 0, 1, 1, 0),
            "speed",
            "translation speed 0.169706 m/s is beyond limits.max_speed_m_s",
        ),
        (MotionValues(0, 0, math.radians(-11), 1, 1, 0), "rotation", "rotation -11 deg/s"),
        (MotionValues(0, 0, 0, 1, 1.6, 0.01), "scale", "scale 1.6 is beyond the limits' scale range [0.75, 1.5]"),
        (MotionValues(0, 0, 0, 1, 1.4, 0.05), "scale_rate", "ramp over 16 s or more"),
        (MotionValues(0, 0, 0, 1, 1.2, 0.0), "scale_rate", "scaling from 1 to 1.2 at once"),
    ],
)
def test_each_excess_names_its_limit_and_the_fix_in_one_line(motion, quantity, words):
    (found,) = LIM.excesses(motion)
    assert found.quantity == quantity and words in found.explain()
    with pytest.raises(LimitError, match="pass --clamp") as err:
        LIM.check(motion)
    assert "\n" not in str(err.value)


def test_a_scale_that_jumps_from_the_one_in_force_is_an_excess_and_clamps_to_a_ramp_from_it():
    m = MotionValues(0, 0, 0, 1.4, 1.4, 0.0)
    (found,) = LIM.excesses(m, from_scale=1.0)
    assert "scaling from 1 to 1.4 at once" in found.explain() and found.need_s == pytest.approx(16.0)
    assert LIM.clamp(m, from_scale=1.0) == (0, 0, 0, 1.0, 1.4, pytest.approx(0.025))
    assert LIM.excesses(LIM.clamp(m, from_scale=1.0), from_scale=1.0) == []


@settings(max_examples=300, deadline=None)
@given(motions, st.one_of(st.none(), st.floats(min_value=0.75, max_value=1.5)))
def test_clamp_lands_within_every_limit_and_is_idempotent(m, from_scale):
    c = LIM.clamp(m, from_scale)
    assert all(math.isfinite(v) for v in c)
    assert math.hypot(c.vx, c.vy) <= LIM.max_speed_m_s * (1 + 1e-12)
    assert abs(c.omega) <= LIM.max_omega_rad_s * (1 + 1e-12)
    assert LIM.min_scale <= c.scale <= LIM.max_scale and LIM.min_scale <= c.scale_target <= LIM.max_scale
    assert abs(c.scale_rate) <= LIM.max_scale_rate
    assert LIM.excesses(c, from_scale) == []
    assert LIM.clamp(c, from_scale) == c
    if not LIM.excesses(m, from_scale):  # within the limits: untouched
        assert c == m


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite)
def test_the_stick_never_goes_beyond_and_full_deflection_is_the_limit(x, y, w):
    vx, vy, omega = LIM.stick(x, y, w)
    assert math.hypot(vx, vy) <= LIM.max_speed_m_s * (1 + 1e-12) and abs(omega) <= LIM.max_omega_rad_s
    assert LIM.stick(1.0, 0.0, -1.0) == (LIM.max_speed_m_s, 0.0, -LIM.max_omega_rad_s)


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(st.none(), st.floats(min_value=0.75, max_value=1.5)),
    positive,
    positive,
    finite,
    st.floats(min_value=0, max_value=1e6),
)
def test_a_ramp_from_the_scale_in_force_never_jumps_nor_runs_faster_than_the_limit(s_now, scale, target, rate, dt):
    start, goal, speed = LIM.ramp_from(s_now, scale, target, rate)
    if s_now is not None:
        assert start == s_now  # no jump
    assert LIM.min_scale <= start <= LIM.max_scale and LIM.min_scale <= goal <= LIM.max_scale
    assert 0 <= speed <= LIM.max_scale_rate
    if abs(goal - start) > 1e-9:
        assert speed > 0  # "at once" is a ramp, not a standstill
