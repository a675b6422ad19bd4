"""The controller against the paper's law worked out by hand, the estimator, the scale ramp."""

import math

import numpy as np
import pytest

from phalanx.agents.controller import Controller, OperatorOutcome
from phalanx.agents.inputs import operator_input
from phalanx.agents.tracker import Observation
from phalanx.scenario.limits import LimitsSpec
from phalanx.wire.messages import OperatorCommand, pack_f32
from tests.agents import synthetic as S


def observation(positions, measured=None, tracked=None, rho=None):
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    k = len(p)
    measured = np.ones(k, bool) if measured is None else np.asarray(measured, bool)
    tracked = measured.copy() if tracked is None else np.asarray(tracked, bool)
    rho = np.hypot(p[:, 0], p[:, 1]) if rho is None else np.asarray(rho, dtype=float)
    return Observation(p, rho, np.arctan2(p[:, 1], p[:, 0]), measured, tracked)


def command(seq, neighbors=(2, 3), translation=None, rotation=None, scaling=None, robot=1, **kw):
    zero = [0.0] * len(neighbors)
    translation, rotation, scaling = (zero if x is None else x for x in (translation, rotation, scaling))
    return operator_input(
        OperatorCommand(
            robot=robot,
            seq=seq,
            neighbors=list(neighbors),
            sigma_translation=pack_f32(translation),
            sigma_rotation=pack_f32(rotation),
            sigma_scaling=pack_f32(scaling),
            **kw,
        )
    )


FOLLOW_ANY_SHAPE = LimitsSpec(shape_first_error_m=1.0)
"""The law by hand, with edges far off their lengths: the shape-first guard out of the way."""


def ramped(ctl: Controller, now: float) -> None:
    """Let the sigma in use reach the command's (the robot ramps it at ``max_accel_m_s2``) without
    advancing any estimator: a long step with nothing measured."""
    k = len(ctl.neighbors)
    ctl.step(observation(np.ones((k, 2)), measured=[False] * k), now=now, dt=10.0)


def test_the_command_is_the_papers_law_by_hand():
    # robot 1 sees robot 2 at (1, 0) and robot 3 at (0, 2) in its own frame, estimates edge (1, 2)
    cfg = S.config(
        neighbors=(2, 3),
        guess=((1.0, 0.0), (0.0, 2.0)),
        distances=(0.9, 2.5),
        estimates=(True, False),
        kappa=1.5,
        limits=FOLLOW_ANY_SHAPE,
    )
    ctl = Controller(cfg)
    ctl.accept_operator(command(1, translation=(0.2, -0.1)), now=0.0)
    ramped(ctl, 0.0)
    ctl.muhat[:] = [0.04, 0.07]  # the 0.07 must not count: robot 1 does not estimate edge (1, 3)
    out = ctl.step(observation([(1.0, 0.0), (0.0, 2.0)]), now=0.0, dt=0.0)
    # zhat from each neighbour to robot 1: (-1, 0) and (0, -1)
    # e_2 = 1 - 0.9 - 0.04 = 0.06 -> -1.5 * 0.06 + 0.2 = 0.11 along (-1, 0)
    # e_3 = 2 - 2.5 = -0.5       -> -1.5 * -0.5 - 0.1 = 0.65 along (0, -1)
    np.testing.assert_allclose(out.velocity, [-0.11, -0.65], atol=1e-7)
    np.testing.assert_allclose(out.errors, [0.06, -0.5], atol=1e-7)


def test_the_scale_enters_the_error_and_the_sigma():
    cfg = S.config(neighbors=(2,), guess=((3.0, 4.0),), distances=(4.0,), kappa=2.0, limits=FOLLOW_ANY_SHAPE)
    ctl = Controller(cfg)
    ctl.accept_operator(
        command(1, neighbors=(2,), translation=(0.1,), rotation=(0.2,), scale=1.25, scale_target=1.25), 0.0
    )
    ramped(ctl, 0.0)
    out = ctl.step(observation([(3.0, 4.0)]), now=0.0, dt=0.0)
    # e = 5 - 1.25 * 4 = 0; sigma = 0.1 + 1.25 * 0.2 = 0.35; zhat = -(3, 4) / 5
    np.testing.assert_allclose(out.velocity, [-0.21, -0.28], atol=1e-7)


def test_untracked_neighbours_contribute_nothing_and_coasting_ones_do():
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(0.5, 0.5))
    ctl = Controller(cfg)
    lost = ctl.step(observation([(1.0, 0.0), (0.0, 1.0)], measured=[True, False], tracked=[True, False]), 0.0, 0.2)
    np.testing.assert_allclose(lost.velocity, [0.5, 0.0])  # only robot 2 pulls robot 1 toward it
    coasting = ctl.step(observation([(1.0, 0.0), (0.0, 1.0)], measured=[True, False], tracked=[True, True]), 0.2, 0.2)
    np.testing.assert_allclose(coasting.velocity, [0.5, 0.5])
    nothing = ctl.step(observation([(1.0, 0.0), (0.0, 1.0)], measured=[False, False], tracked=[False, False]), 0.4, 0.2)
    np.testing.assert_allclose(nothing.velocity, [0.0, 0.0])


def test_the_estimator_converges_to_rho_minus_s_d_on_the_estimating_end_only():
    c = 1.0
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(1.0, 1.0), estimates=(True, False), c=c)
    ctl = Controller(cfg)
    obs = observation([(1.006, 0.0), (0.0, 0.997)])
    ctl.step(obs, now=0.2, dt=0.2)
    # one exact step from 0: muhat = target * (1 - exp(-c dt))
    assert ctl.muhat[0] == pytest.approx(0.006 * (1 - math.exp(-0.2 * c)), rel=1e-9)
    t = 0.2
    for _ in range(100):  # 20 s of 5 Hz ticks
        t += 0.2
        ctl.step(obs, now=t, dt=0.2)
    assert ctl.muhat[0] == pytest.approx(0.006, abs=1e-9)
    assert ctl.muhat[1] == 0.0
    # the estimated edge's error is then zero: the robot no longer pushes along it
    out = ctl.step(obs, now=t + 0.2, dt=0.2)
    assert out.errors[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(out.velocity, [0.0, -0.003], atol=1e-9)


def test_the_estimator_holds_while_its_neighbour_is_not_measured():
    cfg = S.config(neighbors=(2,), guess=((1.0, 0.0),), distances=(1.0,), estimates=(True,))
    ctl = Controller(cfg)
    ctl.muhat[0] = 0.002
    ctl.step(observation([(1.01, 0.0)], measured=[False], tracked=[True]), now=1.0, dt=0.2)
    assert ctl.muhat[0] == 0.002
    ctl.step(observation([(1.01, 0.0)]), now=1.2, dt=0.0)
    assert ctl.muhat[0] == 0.002  # no time passed


def test_no_operator_command_means_no_motion_parameters_and_unit_scale():
    ctl = Controller(S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0))))
    assert ctl.scale_at(123.0) == (1.0, 0.0)
    np.testing.assert_array_equal(ctl.sigma_at(*ctl.scale_at(123.0)), [0.0, 0.0])
    assert ctl.operator_seq == -1


def test_the_scale_ramps_on_the_robots_own_clock():
    ctl = Controller(
        S.config(
            neighbors=(2, 3),
            guess=((1.0, 0.0), (0.0, 1.0)),
            operator_lease_s=60.0,
            limits=LimitsSpec(max_scale_rate=1.0, min_scale=0.5, max_scale=2.0),
        )
    )
    t0 = 36000.0  # this robot's clock is far from anyone else's; only differences matter
    cmd = command(
        3,
        translation=(0.01, 0.02),
        rotation=(0.1, 0.2),
        scaling=(1.0, -1.0),
        scale=1.0,
        scale_target=1.5,
        scale_rate=0.1,
    )
    assert ctl.accept_operator(cmd, t0) is OperatorOutcome.ACCEPTED
    s, rate = ctl.scale_at(t0 + 2.0)
    assert s == pytest.approx(1.2) and rate == pytest.approx(0.1)
    np.testing.assert_allclose(ctl.sigma_at(s, rate), [0.01 + 1.2 * 0.1 + 0.1 * 1.0, 0.02 + 1.2 * 0.2 - 0.1], rtol=1e-6)
    assert ctl.scale_at(t0 + 5.0) == (1.5, 0.0)
    assert ctl.scale_at(t0 + 60.0) == (1.5, 0.0)
    np.testing.assert_allclose(ctl.sigma_at(1.5, 0.0), [0.01 + 0.15, 0.02 + 0.3], rtol=1e-6)
    # shrinking: the rate's sign follows the target
    ctl.accept_operator(command(4, scale=1.5, scale_target=0.5, scale_rate=0.25), t0 + 10.0)
    s, rate = ctl.scale_at(t0 + 12.0)
    assert s == pytest.approx(1.0) and rate == pytest.approx(-0.25)
    assert ctl.scale_at(t0 + 14.0) == (0.5, 0.0)
    # a command republished with its seq does not restart the ramp; one that says the scale is
    # 1.0 while this robot's is 0.5 does not make it jump: the ramp starts at 0.5
    clamped = ctl.clamped
    ctl.accept_operator(command(5, scale=1.0, scale_target=2.0, scale_rate=0.5), t0 + 20.0)
    assert ctl.clamped == clamped + 1
    assert (
        ctl.accept_operator(command(5, scale=1.0, scale_target=2.0, scale_rate=0.5), t0 + 21.0)
        is OperatorOutcome.RENEWED
    )
    assert ctl.scale_at(t0 + 21.0) == (1.0, 0.5)
    # "at once" (rate 0) is a ramp at max_scale_rate
    ctl.accept_operator(command(6, scale=2.0, scale_target=0.5, scale_rate=0.0), t0 + 30.0)
    assert ctl.scale_at(t0 + 30.5) == (pytest.approx(1.5), -1.0)
    assert ctl.scale_at(t0 + 32.0) == (0.5, 0.0)


def test_operator_arrays_are_reordered_by_neighbour_id():
    ctl = Controller(S.config(neighbors=(2, 3, 4), guess=((1.0, 0.0), (1.0, 1.0), (0.0, 1.0))))
    cmd = command(1, neighbors=(4, 2, 3), translation=(0.4, 0.2, 0.3))
    assert ctl.accept_operator(cmd, 0.0) is OperatorOutcome.ACCEPTED
    np.testing.assert_allclose(ctl.sigma_at(1.0, 0.0), [0.2, 0.3, 0.4], rtol=1e-6)


@pytest.mark.parametrize(
    "bad",
    [
        dict(neighbors=(2, 5)),  # a robot that is not its neighbour
        dict(neighbors=(2,), translation=(0.1,), rotation=(0.1,), scaling=(0.1,)),  # one short
        dict(translation=(0.1, 0.2, 0.3)),  # arrays longer than the ids
        dict(robot=2),  # somebody else's command
        dict(scale=0.0),
        dict(translation=(float("nan"), 0.0)),
    ],
)
def test_a_command_that_does_not_fit_is_a_mismatch_and_changes_nothing(bad):
    ctl = Controller(S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0))))
    ctl.accept_operator(command(1, translation=(0.1, 0.2)), 0.0)
    assert ctl.accept_operator(command(2, **bad), 1.0) is OperatorOutcome.MISMATCH
    assert ctl.operator_seq == 1
    np.testing.assert_allclose(ctl.sigma_at(1.0, 0.0), [0.1, 0.2], rtol=1e-6)


def test_stale_commands_are_ignored():
    ctl = Controller(S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0))))
    assert ctl.accept_operator(command(7, translation=(0.1, 0.2)), 0.0) is OperatorOutcome.ACCEPTED
    assert ctl.accept_operator(command(6, translation=(0.5, 0.5)), 0.1) is OperatorOutcome.STALE
    assert (
        ctl.accept_operator(command(7, translation=(0.5, 0.5)), 0.2) is OperatorOutcome.RENEWED
    )  # same seq: still in force, content ignored
    np.testing.assert_allclose(ctl.sigma_at(1.0, 0.0), [0.1, 0.2], rtol=1e-6)
    assert ctl.accept_operator(command(8, translation=(0.5, 0.5)), 0.3) is OperatorOutcome.ACCEPTED
    np.testing.assert_allclose(ctl.sigma_at(1.0, 0.0), [0.5, 0.5], rtol=1e-6)


def test_the_shape_comes_first_the_motion_fades_out_with_the_edge_error_and_stops_with_a_lost_neighbour():
    """Full motion within shape_first_error_m (5 cm) of every edge, half at 7.5 cm, none from 10 cm
    or with a neighbour lost; the scale ramp waits too (at a fifth of its rate at least)."""
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), distances=(1.0, 1.0), operator_lease_s=60.0)
    ctl = Controller(cfg)
    ctl.accept_operator(command(1, translation=(0.1, 0.0)), 0.0)
    ramped(ctl, 0.0)
    np.testing.assert_allclose(ctl.step(observation([(1.0, 0.0), (0.0, 1.0)]), 0.2, 0.2).sigma, [0.1, 0.0], rtol=1e-6)
    half = ctl.step(observation([(1.075, 0.0), (0.0, 1.0)]), now=0.4, dt=0.2).sigma
    np.testing.assert_allclose(half, [0.05, 0.0], rtol=1e-6)
    assert not ctl.step(observation([(0.88, 0.0), (0.0, 1.0)]), now=0.6, dt=0.2).sigma.any()
    lost = observation([(1.0, 0.0), (0.0, 1.0)], measured=[True, False], tracked=[True, False])
    assert not ctl.step(lost, now=0.8, dt=0.2).sigma.any()
    # the scale ramp: a tick 12 cm off goes on at a fifth of the rate, one at the shape at all of it
    ramp = Controller(cfg)
    ramp.accept_operator(command(1, scale_target=1.5, scale_rate=0.025), 0.0)
    ramp.step(observation([(0.88, 0.0), (0.0, 1.0)]), now=0.0, dt=0.2)
    assert ramp.scale_at(0.2)[0] == pytest.approx(1.0 + 0.025 * 0.2 * 0.2, abs=1e-12)


def test_an_edge_far_off_its_length_is_distorted_not_biased_its_estimator_waits():
    cfg = S.config(neighbors=(2,), guess=((1.0, 0.0),), distances=(1.0,), estimates=(True,))
    ctl = Controller(cfg)
    ctl.step(observation([(1.2, 0.0)]), now=0.2, dt=0.2)  # 20 cm off: no estimate learnt from it
    assert ctl.muhat[0] == 0.0
    ctl.step(observation([(1.004, 0.0)]), now=0.4, dt=0.2)  # 4 mm: a bias, learnt
    assert ctl.muhat[0] == pytest.approx(0.004 * (1 - math.exp(-0.2)), rel=1e-9)


def test_an_estimate_whose_edge_is_then_distorted_lets_go_toward_no_bias_and_learns_again_once_it_is_back():
    """Self-healing census: an estimator learnt -49 mm during a disturbance (inside the 50 mm
    band), the shape that estimate made put its edge 51 mm short, and the estimate was frozen
    there for good; the square stayed 0.1 m off. Now it decays at the estimator's rate c."""
    c = 1.0
    cfg = S.config(neighbors=(2,), guess=((1.0, 0.0),), distances=(1.0,), estimates=(True,), c=c)
    ctl = Controller(cfg)
    ctl.muhat[0] = -0.049
    t = 0.0
    for _ in range(5):  # 1 s at 5 Hz, the edge 51 mm short: beyond shape_first_error_m
        t += 0.2
        out = ctl.step(observation([(0.949, 0.0)]), now=t, dt=0.2)
    assert ctl.muhat[0] == pytest.approx(-0.049 * math.exp(-1.0 * c), rel=1e-9)
    assert out.errors[0] < -0.02  # the robot sees the distortion again and pushes against it
    for _ in range(50):  # 10 s more: the estimate is gone
        t += 0.2
        ctl.step(observation([(0.949, 0.0)]), now=t, dt=0.2)
    assert abs(ctl.muhat[0]) < 1e-5
    ctl.step(observation([(1.004, 0.0)]), now=t + 0.2, dt=0.2)  # back within the band: a bias is learnt again
    assert ctl.muhat[0] > 0.0
