"""The distance-based gradient control law with motion parameters and bias estimators.

For robot ``i`` and its edge ``k = (i, j)``, everything in ``i``'s own body frame::

    zhat      = (p_i - p_j) / ||p_i - p_j||                 (unit vector from j to i)
    e_k       = rho_k - s * d_k - [i estimates k] * muhat_k (error as robot i sees it)
    u_i^(k)   = zhat * (-kappa * e_k + sigma_i^(k))
    muhat_k'  = c * (rho_k - s * d_k - muhat_k)             (only on the robot that estimates k)

``rho_k`` is robot ``i``'s measured range to ``j`` [m], ``s`` the operator's scale factor,
``sigma`` the motion parameters [m/s], ``kappa`` [1/s] and ``c`` [1/s] gains.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from phalanx.core.graph import as_edges


def edge_errors(
    rho: npt.ArrayLike, d: npt.ArrayLike, scale: float, muhat: npt.ArrayLike, estimates: npt.ArrayLike
) -> np.ndarray:
    """Per-edge errors ``e_k`` (k,) [m] as robot ``i`` sees them."""
    rho = np.asarray(rho, dtype=float)
    return rho - scale * np.asarray(d, dtype=float) - np.where(estimates, muhat, 0.0)


def robot_velocity(
    zhat: npt.ArrayLike,
    rho: npt.ArrayLike,
    d: npt.ArrayLike,
    scale: float,
    muhat: npt.ArrayLike,
    estimates: npt.ArrayLike,
    sigma: npt.ArrayLike,
    kappa: float,
) -> np.ndarray:
    """Robot ``i``'s velocity command (2,) [m/s; i's body frame] from its k neighbour measurements.

    ``zhat`` (k, 2) unit vectors from each neighbour to ``i`` [i's frame], ``rho`` (k,) ranges [m],
    ``d`` (k,) desired distances [m], ``muhat`` (k,) bias estimates [m], ``estimates`` (k,) bool,
    ``sigma`` (k,) motion parameters [m/s].
    """
    zhat = np.asarray(zhat, dtype=float).reshape(-1, 2)
    e = edge_errors(rho, d, scale, muhat, estimates)
    gain = -kappa * e + np.asarray(sigma, dtype=float)
    u: np.ndarray = gain @ zhat
    return u


def estimator_step(
    muhat: npt.ArrayLike, rho: npt.ArrayLike, d: npt.ArrayLike, scale: float, c: float, dt: float
) -> np.ndarray:
    """Advance ``muhat' = c (rho - s d - muhat)`` by ``dt`` [s] with ``rho`` held (exact, stable for any c dt)."""
    target = np.asarray(rho, dtype=float) - scale * np.asarray(d, dtype=float)
    muhat = np.asarray(muhat, dtype=float)
    stepped: np.ndarray = target + (muhat - target) * np.exp(-c * dt)
    return stepped


def potential(edges: npt.ArrayLike, positions: npt.ArrayLike, d: npt.ArrayLike) -> float:
    """``V = 1/2 sum_k (||z_k|| - d_k)^2`` [m^2]."""
    p = np.asarray(positions, dtype=float)
    e = as_edges(edges, len(p))
    lengths = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
    return 0.5 * float(np.sum((lengths - np.asarray(d)) ** 2))


def stacked_velocity(
    edges: npt.ArrayLike,
    positions: npt.ArrayLike,
    d: npt.ArrayLike,
    kappa: float = 1.0,
    scale: float = 1.0,
    range_offsets: npt.ArrayLike | None = None,
    muhat: npt.ArrayLike | None = None,
    estimator: npt.ArrayLike | None = None,
    sigma: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Every robot's velocity (n, 2) [m/s; the frame of ``positions``] from exact relative positions.

    A centralised evaluation of the same law for analysis and tests. ``range_offsets`` (m, 2)
    adds to the range robot tail/head reads on each edge [m]; ``muhat`` (m,) and ``estimator``
    (m,) (index of the estimating robot, or -1) switch estimators on; ``sigma`` (m, 2) gives the
    motion parameter each end of each edge uses.
    """
    p = np.asarray(positions, dtype=float)
    e = as_edges(edges, len(p))
    m = len(e)
    z = p[e[:, 0]] - p[e[:, 1]]
    length = np.linalg.norm(z, axis=1)
    zhat = z / length[:, None]
    offsets = np.zeros((m, 2)) if range_offsets is None else np.asarray(range_offsets, dtype=float)
    mu = np.zeros(m) if muhat is None else np.asarray(muhat, dtype=float)
    est = np.full(m, -1) if estimator is None else np.asarray(estimator)
    sig = np.zeros((m, 2)) if sigma is None else np.asarray(sigma, dtype=float)
    u = np.zeros_like(p)
    for end, sign in ((0, 1.0), (1, -1.0)):
        robot = e[:, end]
        err = edge_errors(length + offsets[:, end], d, scale, mu, est == robot)
        np.add.at(u, robot, (sign * zhat) * (-kappa * err + sig[:, end])[:, None])
    return u
