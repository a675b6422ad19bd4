"""Motion parameters ``sigma``: how each robot turns a body-frame shape motion into scalars.

At the desired shape robot ``i`` moves with ``v_i = sum_j sigma_ij zhat_ij``. The operator picks
the shape's motion in its own frame (centroid velocity, angular velocity about the centroid,
scaling rate); each robot's sigmas are the minimum-norm solution of the 2 x deg(i) system
``Z_i sigma_i = v_i``. Sigmas are scalars attached to edges, so no robot needs a shared frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phalanx.core.graph import as_edges, neighbors
from phalanx.errors import ShapeError

MOTION_COMPONENTS = ("vx", "vy", "omega", "scale_rate")


def shape_velocities(positions: np.ndarray, vx: float, vy: float, omega: float, scale_rate: float) -> np.ndarray:
    """The rigid-body-plus-scaling velocity field (n, 2) [m/s; shape frame] at ``positions``.

    ``v_i = (vx, vy) + omega x (p_i - c) + scale_rate (p_i - c)`` with ``c`` the centroid;
    ``omega`` [rad/s], ``scale_rate`` [1/s].
    """
    p = np.asarray(positions, dtype=float)
    r = p - p.mean(axis=0)
    rot = np.column_stack([-r[:, 1], r[:, 0]])
    return np.array([vx, vy]) + omega * rot + scale_rate * r


@dataclass(frozen=True, eq=False)
class MotionBasis:
    """Per-robot sigma bases: ``per_robot[i]`` is (deg_i, 4), columns for unit vx, vy, omega, scale_rate.

    ``edge_index[i]`` (deg_i,) names the edges in the same row order.
    """

    edge_index: list[np.ndarray]
    per_robot: list[np.ndarray]

    def sigmas(self, robot: int, vx: float = 0.0, vy: float = 0.0, omega: float = 0.0, scale_rate: float = 0.0) -> np.ndarray:
        """Robot ``robot``'s sigmas (deg,) [m/s] for a shape motion."""
        return self.per_robot[robot] @ np.array([vx, vy, omega, scale_rate], dtype=float)


def motion_basis(edges, positions: np.ndarray) -> MotionBasis:
    """Minimum-norm sigma bases at the desired shape ``positions`` (n, 2) [m; shape frame].

    Raises ``ShapeError`` if some robot's neighbour directions do not span the plane (it could
    not follow an arbitrary motion).
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = as_edges(edges, n)
    unit = np.eye(4)
    fields = np.stack([shape_velocities(p, *unit[c]) for c in range(4)], axis=2)  # (n, 2, 4)
    index = neighbors(e, n)
    per_robot = []
    for i in range(n):
        ks = index[i]
        others = np.where(e[ks, 0] == i, e[ks, 1], e[ks, 0])
        z = p[i] - p[others]
        Z = (z / np.linalg.norm(z, axis=1)[:, None]).T  # (2, deg)
        if len(ks) == 0 or np.linalg.matrix_rank(Z, tol=1e-9) < 2:
            raise ShapeError(
                f"robot {i + 1}'s neighbour directions do not span the plane, so it cannot follow "
                "an arbitrary shape motion; give it a second, non-collinear neighbour"
            )
        per_robot.append(np.linalg.pinv(Z) @ fields[i])
    return MotionBasis(edge_index=index, per_robot=per_robot)
