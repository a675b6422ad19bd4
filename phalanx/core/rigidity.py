"""Rigidity matrix and infinitesimal rigidity in 2D."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from phalanx.core.graph import as_edges


def rigidity_matrix(edges: npt.ArrayLike, positions: npt.ArrayLike) -> np.ndarray:
    """Rigidity matrix ``R`` (m, 2n): row ``k`` has ``z_k^T`` at the tail's columns, ``-z_k^T`` at the head's.

    ``R = d/dp (1/2 ||z_k||^2)``, so ``R p'`` are the rates of change of the squared half lengths.
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = as_edges(edges, n)
    z = p[e[:, 0]] - p[e[:, 1]]
    R = np.zeros((len(e), 2 * n))
    k = np.arange(len(e))
    for axis in range(2):
        R[k, 2 * e[:, 0] + axis] = z[:, axis]
        R[k, 2 * e[:, 1] + axis] = -z[:, axis]
    return R


def rigidity_rank_needed(n: int) -> int:
    """Rank of the rigidity matrix of an infinitesimally rigid framework of ``n`` points in 2D."""
    if n <= 1:
        return 0
    return 2 * n - 3


def is_infinitesimally_rigid(edges: npt.ArrayLike, positions: npt.ArrayLike, tol: float = 1e-9) -> bool:
    """Whether the framework ``(G, p)`` is infinitesimally rigid in 2D (rank R = 2n - 3).

    ``tol`` is relative to the largest singular value.
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    if n <= 1:
        return True
    R = rigidity_matrix(edges, p)
    if R.size == 0:
        return False
    sv = np.linalg.svd(R, compute_uv=False)
    rank = int(np.sum(sv > tol * max(sv[0], 1e-300)))
    return rank == rigidity_rank_needed(n)
