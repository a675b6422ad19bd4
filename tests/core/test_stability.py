"""The delay margin of the sampled gradient law, against independent computations: the roots of
the delay-difference equation's characteristic polynomial, and a finite-difference Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.core import shapes
from phalanx.core.stability import delay_margin_g, delay_margin_gain, gradient_modes


def spectral_radius(g: float, d: int) -> float:
    """Largest root modulus of z^(d+1) - z^d + g (e[k+1] = e[k] - g e[k-d])."""
    coeffs = np.zeros(d + 2)
    coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, g
    if d == 0:
        coeffs = np.array([1.0, -1.0 + g])
    return float(np.abs(np.roots(coeffs)).max())


@pytest.mark.parametrize("d", [0, 1, 2, 3, 5, 8])
def test_the_margin_is_where_the_roots_leave_the_unit_circle(d):
    g = float(delay_margin_g(d))
    assert spectral_radius(0.98 * g, d) < 1.0 < spectral_radius(1.02 * g, d)


def test_the_modes_are_the_linearised_gradient_flows_rates():
    shape = shapes.square(1.0)
    p = shape.positions
    edges = shape.edges

    def errors(x):
        q = x.reshape(-1, 2)
        return np.linalg.norm(q[edges[:, 0]] - q[edges[:, 1]], axis=1) - shape.distances

    def flow(x):  # the gradient law with kappa = 1, every robot at once
        q = x.reshape(-1, 2)
        u = np.zeros_like(q)
        z = q[edges[:, 0]] - q[edges[:, 1]]
        zhat = z / np.linalg.norm(z, axis=1, keepdims=True)
        e = errors(x)
        np.add.at(u, edges[:, 0], -zhat * e[:, None])
        np.add.at(u, edges[:, 1], zhat * e[:, None])
        return u.ravel()

    x0, h = p.ravel(), 1e-6
    jac = np.array([(flow(x0 + h * v) - flow(x0 - h * v)) / (2 * h) for v in np.eye(len(x0))]).T
    flow_modes = np.sort(-np.linalg.eigvals(jac).real)[-len(edges) :]  # the rigid motions are the zeros
    assert np.allclose(np.sort(gradient_modes(edges, p)), flow_modes, atol=1e-5)
    assert gradient_modes(edges, p).max() == pytest.approx(2 + np.sqrt(2))  # the paper's square


def test_the_gain_margin_falls_with_the_delay_in_ticks():
    k = delay_margin_gain([0.0, 0.2, 0.4, 1.0], 5.0, 2 + np.sqrt(2))
    assert k[0] == pytest.approx(2 / (0.2 * (2 + np.sqrt(2))))
    assert np.all(np.diff(k) < 0)
