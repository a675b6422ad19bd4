"""Property tests of the one sigma <-> body-frame motion map and the one scale ramp.

The forward map (:meth:`MotionBasis.sigma_bases` + :func:`combined_sigma`) is checked against
an independent computation, the rigid-body-plus-scaling velocity field of the shape, and the
inverse (:func:`motion_from_sigmas`) against the motion that was put in. Shapes are random
minimally rigid graphs (Henneberg type-I: each new robot joins two earlier ones) on random
points; commands are random.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from phalanx.core.motion import combined_sigma, motion_basis, motion_from_sigmas, scale_ramp


def random_rigid_shape(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) [m] in a 4 m box and the edges of a minimally rigid graph on them."""
    rng = np.random.default_rng(seed)
    while True:
        p = rng.uniform(-2.0, 2.0, size=(n, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 10
        if d.min() > 0.3:
            break
    edges = [(0, 1), (0, 2), (1, 2)]
    for i in range(3, n):
        a, b = rng.choice(i, size=2, replace=False)
        edges += [(int(a), i), (int(b), i)]
    return p, np.array(edges)


def directions(p: np.ndarray, edges: np.ndarray, basis, i: int) -> np.ndarray:
    """Unit vectors (deg, 2) from each neighbour to robot ``i``, in the basis's edge order."""
    ks = basis.edge_index[i]
    others = np.where(edges[ks, 0] == i, edges[ks, 1], edges[ks, 0])
    z = p[i] - p[others]
    return z / np.linalg.norm(z, axis=1)[:, None]


def rigid_field(p: np.ndarray, vx: float, vy: float, omega: float, scale_rate: float) -> np.ndarray:
    """Velocities (n, 2) of a shape translating, rotating about and growing from its centroid."""
    r = p - p.mean(axis=0)
    return np.array([vx, vy]) + omega * np.column_stack([-r[:, 1], r[:, 0]]) + scale_rate * r


motions = st.tuples(
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),  # vx, vy [m/s], omega [rad/s]
    st.floats(0.3, 3.0),
    st.floats(-0.2, 0.2),  # scale, scale rate [1/s]
)


@settings(max_examples=120, deadline=None)
@given(n=st.integers(3, 9), seed=st.integers(0, 2**31 - 1), motion=motions)
def test_sigmas_move_every_robot_with_the_rigid_body_motion(n, seed, motion):
    vx, vy, omega, s, s_dot = motion
    p, edges = random_rigid_shape(n, seed)
    basis = motion_basis(edges, p)
    # at scale s the shape is s * p about its centroid; directions do not change with scale
    scaled = p.mean(axis=0) + s * (p - p.mean(axis=0))
    expected = rigid_field(scaled, vx, vy, omega, 0.0) + s_dot * (p - p.mean(axis=0))
    for i in range(n):
        b = basis.sigma_bases(i, vx, vy, omega)
        sigma = combined_sigma(b.translation, b.rotation, b.scaling, s, s_dot)
        v = sigma @ directions(p, edges, basis, i)
        np.testing.assert_allclose(v, expected[i], atol=1e-9)


@settings(max_examples=120, deadline=None)
@given(
    n=st.integers(3, 9), seed=st.integers(0, 2**31 - 1), motion=motions, wire=st.booleans(), subset=st.integers(1, 9)
)
def test_inverse_recovers_the_commanded_motion(n, seed, motion, wire, subset):
    vx, vy, omega, _, _ = motion
    p, edges = random_rigid_shape(n, seed)
    basis = motion_basis(edges, p)
    heard = {}
    for i in range(min(subset, n)):  # any non-empty set of robots heard determines the motion
        b = basis.sigma_bases(i, vx, vy, omega)
        t, r = b.translation, b.rotation
        if wire:  # sigmas travel as float32
            t, r = t.astype(np.float32), r.astype(np.float32)
        heard[i] = (t, r)
    got = motion_from_sigmas(basis, heard)
    tol = 2e-6 if wire else 1e-10
    np.testing.assert_allclose(got, (vx, vy, omega), atol=tol)


def test_inverse_ignores_what_does_not_fit_and_says_none_when_nothing_does():
    p, edges = random_rigid_shape(5, 3)
    basis = motion_basis(edges, p)
    good = basis.sigma_bases(0, 0.1, -0.2, 0.3)
    wrong_length = (np.zeros(7), np.zeros(7))
    assert motion_from_sigmas(basis, {1: wrong_length, 9: wrong_length}) is None
    got = motion_from_sigmas(basis, {0: (good.translation, good.rotation), 1: wrong_length})
    np.testing.assert_allclose(got, (0.1, -0.2, 0.3), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(s0=st.floats(0.1, 5.0), target=st.floats(0.1, 5.0), rate=st.floats(-2.0, 2.0).filter(lambda r: abs(r) > 1e-3))
def test_scale_ramp_heads_for_the_target_and_its_rate_integrates_to_the_scale(s0, target, rate):
    e = np.linspace(-1.0, abs(target - s0) / abs(rate) + 2.0, 4001)
    s, s_dot = scale_ramp(s0, target, rate, e)
    assert s[0] == s0 and s_dot[0] == 0.0  # before the ramp: the start, at rest
    lo, hi = min(s0, target), max(s0, target)
    assert np.all((s >= lo - 1e-12) & (s <= hi + 1e-12))  # never overshoots, whatever rate's sign
    assert np.all(np.sign(s_dot) * np.sign(target - s0) >= 0)  # always toward the target
    np.testing.assert_allclose(s[-1], target, atol=1e-12)
    assert s_dot[-1] == 0.0
    # the rate is the derivative of the scale: its integral over the grid is the change
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (s_dot[1:] + s_dot[:-1]) * np.diff(e))])
    np.testing.assert_allclose(s, s0 + integral, atol=abs(rate) * (e[1] - e[0]) + 1e-9)


def test_scale_ramp_scalars_stay_scalars():
    s, s_dot = scale_ramp(1.0, 2.0, 0.5, 1.0)
    assert isinstance(s, float) and isinstance(s_dot, float)
    assert (s, s_dot) == (1.5, 0.5)
    assert scale_ramp(1.0, 1.0, 0.5, 3.0) == (1.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(
    s0=st.floats(0.1, 5.0),
    target=st.floats(0.1, 5.0),
    rate=st.floats(-2.0, 2.0),
    elapsed=st.one_of(st.floats(-10.0, 10.0), st.sampled_from([0.0, -0.0, math.inf, -math.inf, math.nan])),
)
def test_scale_ramp_of_one_time_equals_the_array_form(s0, target, rate, elapsed):
    """A float time takes a path of its own; it gives the array form's values, bit for bit."""
    s, s_dot = scale_ramp(s0, target, rate, elapsed)
    with np.errstate(invalid="ignore"):  # 0 * inf, in both forms
        s_arr, s_dot_arr = scale_ramp(s0, target, rate, np.array([elapsed]))
    np.testing.assert_array_equal([s, s_dot], [s_arr[0], s_dot_arr[0]])
