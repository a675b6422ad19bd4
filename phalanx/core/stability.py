"""Linearised stability of the sampled, delayed gradient law (the delay map's theory line).

Near the desired shape the distance errors ``e`` (m,) of the gradient law
``u_i = -kappa sum_k zhat_k (rho_k - d_k)`` move as ``e' = -kappa M e`` with
``M = R_n R_n^T`` (``R_n`` the rigidity matrix with unit-vector rows), so each eigenvector of
``M`` is a mode with rate ``kappa lambda``. A robot ticking every ``T`` [s] that acts on a
measurement ``d`` ticks old turns a mode into ``e[k+1] = e[k] - g e[k - d]`` with
``g = kappa lambda T``, whose roots stay inside the unit circle iff
``0 < g < 2 sin(pi / (2 (2 d + 1)))`` (the classic bound for this delay-difference equation;
``d = 0`` gives Euler's ``g < 2``). The fastest mode, ``lambda_max``, sets the largest stable gain.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from phalanx.core.rigidity import rigidity_matrix


def gradient_modes(edges: npt.ArrayLike, positions: npt.ArrayLike) -> np.ndarray:
    """Eigenvalues (m,) [dimensionless], ascending, of ``M = R_n R_n^T`` at ``positions`` (n, 2) [m]
    for ``edges`` (m, 2) (0-based robot indices): the linearised law's mode rates per unit gain."""
    p = np.asarray(positions, dtype=float)
    r = rigidity_matrix(edges, p)
    lengths = np.linalg.norm(r, axis=1) / math.sqrt(2.0)  # a row holds z_k and -z_k
    r = r / lengths[:, None]
    return np.linalg.eigvalsh(r @ r.T)


def delay_margin_g(ticks: npt.ArrayLike) -> np.ndarray:
    """The largest stable ``g`` of ``e[k+1] = e[k] - g e[k - d]`` for ``d`` = ``ticks`` (>= 0)."""
    d = np.asarray(ticks, dtype=float)
    return 2.0 * np.sin(math.pi / (2.0 * (2.0 * d + 1.0)))


def delay_margin_gain(delay_s: npt.ArrayLike, rate_hz: float, lambda_max: float) -> np.ndarray:
    """The largest stable gain kappa [1/s] for a measurement ``delay_s`` [s] old, ticking at
    ``rate_hz`` [Hz], fastest mode ``lambda_max``: the delay in whole ticks (rounded to the nearest,
    docs/REPRODUCTION.md says why) through :func:`delay_margin_g`."""
    period = 1.0 / rate_hz
    ticks = np.round(np.asarray(delay_s, dtype=float) / period)
    return delay_margin_g(ticks) / (lambda_max * period)
