"""Motion parameters ``sigma``: how each robot turns a body-frame shape motion into scalars.

At the desired shape robot ``i`` moves with ``v_i = sum_j sigma_ij zhat_ij``. The operator picks
the shape's motion in its own frame (centroid velocity, angular velocity about the centroid,
scaling rate); each robot's sigmas are the minimum-norm solution of the 2 x deg(i) system
``Z_i sigma_i = v_i``. Sigmas are scalars attached to edges, so no robot needs a shared frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np
import numpy.typing as npt

from phalanx.core.graph import as_edges, neighbors
from phalanx.errors import ShapeError


def shape_velocities(positions: np.ndarray, vx: float, vy: float, omega: float, scale_rate: float) -> np.ndarray:
    """The rigid-body-plus-scaling velocity field (n, 2) [m/s; shape frame] at ``positions``.

    ``v_i = (vx, vy) + omega x (p_i - c) + scale_rate (p_i - c)`` with ``c`` the centroid;
    ``omega`` [rad/s], ``scale_rate`` [1/s].
    """
    p = np.asarray(positions, dtype=float)
    r = p - p.mean(axis=0)
    rot = np.column_stack([-r[:, 1], r[:, 0]])
    v: np.ndarray = np.array([vx, vy]) + omega * rot + scale_rate * r
    return v


@dataclass(frozen=True, eq=False)
class MotionBasis:
    """Per-robot sigma bases: ``per_robot[i]`` is (deg_i, 4), columns for unit vx, vy, omega, scale_rate.

    ``edge_index[i]`` (deg_i,) names the edges in the same row order.
    """

    edge_index: list[np.ndarray]
    per_robot: list[np.ndarray]

    def sigmas(
        self, robot: int, vx: float = 0.0, vy: float = 0.0, omega: float = 0.0, scale_rate: float = 0.0
    ) -> np.ndarray:
        """Robot ``robot``'s sigmas (deg,) [m/s] for a shape motion."""
        sigma: np.ndarray = self.per_robot[robot] @ np.array([vx, vy, omega, scale_rate], dtype=float)
        return sigma

    def sigma_bases(self, robot: int, vx: float, vy: float, omega: float) -> SigmaBases:
        """What an operator command carries for robot ``robot`` (index): its three sigma bases.

        ``translation`` moves the shape at (vx, vy) [m/s; shape frame], ``rotation`` turns it at
        ``omega`` [rad/s] at scale 1, ``scaling`` grows it at 1/s. A robot combines them with
        :func:`combined_sigma`.
        """
        b = self.per_robot[robot]
        return SigmaBases(
            translation=b[:, :2] @ np.array([vx, vy], dtype=float),
            rotation=b[:, 2] * float(omega),
            scaling=b[:, 3].copy(),
        )


@dataclass(frozen=True, eq=False)
class SigmaBases:
    """One robot's sigma bases (deg,) [m/s], in its edge order: translation, rotation (at scale
    1), scaling (per unit scale rate)."""

    translation: np.ndarray
    rotation: np.ndarray
    scaling: np.ndarray


def combined_sigma(
    translation: npt.ArrayLike, rotation: npt.ArrayLike, scaling: npt.ArrayLike, scale: float, scale_rate: float
) -> np.ndarray:
    """The motion parameters (deg,) [m/s] a robot applies at scale ``s`` and scale rate ``s'`` [1/s].

    ``sigma = translation + s rotation + s' scaling``: rotating a shape of scale ``s`` at
    ``omega`` moves every robot ``s`` times as fast as at scale 1; translation does not scale.
    """
    return (
        np.asarray(translation, dtype=float)
        + scale * np.asarray(rotation, dtype=float)
        + scale_rate * np.asarray(scaling, dtype=float)
    )


def motion_from_sigmas(
    basis: MotionBasis, heard: dict[int, tuple[np.ndarray, np.ndarray]]
) -> tuple[float, float, float] | None:
    """The shape motion ``(vx, vy, omega)`` [m/s; shape frame], [rad/s] that produced the sigmas heard.

    ``heard`` maps robot index to its ``(translation, rotation)`` sigma bases. Sigmas are linear
    in the motion (``sigma_i = B_i m``), so this is the least-squares solution over every robot
    heard (exact for sigmas from :meth:`MotionBasis.sigma_bases`, up to their float32 rounding
    on the wire). Robots whose arrays do not fit their degree are left out; None if none fit.
    """
    rows_t, rhs_t, rows_r, rhs_r = [], [], [], []
    for i, (translation, rotation) in heard.items():
        if not 0 <= i < len(basis.per_robot):
            continue
        b = basis.per_robot[i]
        t = np.asarray(translation, dtype=float)
        r = np.asarray(rotation, dtype=float)
        if t.shape != (b.shape[0],) or r.shape != (b.shape[0],):
            continue
        rows_t.append(b[:, :2])
        rhs_t.append(t)
        rows_r.append(b[:, 2:3])
        rhs_r.append(r)
    if not rows_t:
        return None
    vxy = np.linalg.lstsq(np.vstack(rows_t), np.concatenate(rhs_t), rcond=None)[0]
    omega = np.linalg.lstsq(np.vstack(rows_r), np.concatenate(rhs_r), rcond=None)[0]
    return float(vxy[0]), float(vxy[1]), float(omega[0])


@overload
def scale_ramp(scale0: float, target: float, rate: float, elapsed: float) -> tuple[float, float]: ...


@overload
def scale_ramp(scale0: float, target: float, rate: float, elapsed: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def scale_ramp(
    scale0: float, target: float, rate: float, elapsed: float | np.ndarray
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """The scale ``s`` and its rate ``s'`` [1/s] ``elapsed`` [s] after a ramp was commanded.

    The ramp starts at ``scale0`` and moves toward ``target`` at ``|rate|`` per second (the sign
    of ``rate`` is not trusted: the direction is always toward the target), then holds the
    target with ``s' = 0``. Before the ramp (``elapsed < 0``) it is at ``scale0``. ``elapsed``
    may be an array; the result then has its shape.
    """
    gap = float(target) - float(scale0)
    speed = abs(float(rate))
    if isinstance(elapsed, (float, int)) and math.isfinite(elapsed + gap + speed):  # one time: the same steps in floats
        step = min(speed * max(float(elapsed), 0.0), abs(gap))
        direction = 1.0 if gap > 0 else -1.0 if gap < 0 else 0.0
        return float(scale0) + direction * step, (direction * speed if step < abs(gap) and elapsed >= 0 else 0.0)
    raw = np.asarray(elapsed, dtype=float)
    e = np.maximum(raw, 0.0)
    step = np.minimum(speed * e, abs(gap))
    direction = float(np.sign(gap))
    s = float(scale0) + direction * step
    s_dot = np.where((step < abs(gap)) & (raw >= 0), direction * speed, 0.0)
    if np.ndim(elapsed) == 0:
        return float(s), float(s_dot)
    return s, s_dot


def motion_basis(edges: npt.ArrayLike, positions: npt.ArrayLike) -> MotionBasis:
    """Minimum-norm sigma bases at the desired shape ``positions`` (n, 2) [m; shape frame].

    Raises ``ShapeError`` if some robot's neighbour directions do not span the plane (it could
    not follow an arbitrary motion).
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = as_edges(edges, n)
    fields = _unit_fields(p)
    index = neighbors(e, n)
    per_robot = [_robot_basis(e, p, fields[i], index[i], i) for i in range(n)]
    return MotionBasis(edge_index=index, per_robot=per_robot)


def robot_motion_basis(edges: npt.ArrayLike, positions: npt.ArrayLike, robot: int) -> np.ndarray:
    """Robot ``robot``'s (index) sigma basis (deg, 4): ``motion_basis(edges, positions).per_robot[robot]``,
    computed for that robot alone (the same bits; a fleet of n robots does not cost n bases)."""
    p = np.asarray(positions, dtype=float)
    e = as_edges(edges, len(p))
    ks = np.flatnonzero((e[:, 0] == robot) | (e[:, 1] == robot))
    return _robot_basis(e, p, _unit_fields(p)[robot], ks, robot)


def _unit_fields(p: np.ndarray) -> np.ndarray:
    """The velocity fields (n, 2, 4) of unit vx, vy, omega and scale rate at positions ``p``."""
    unit = np.eye(4)
    return np.stack([shape_velocities(p, *unit[c]) for c in range(4)], axis=2)


def _robot_basis(e: np.ndarray, p: np.ndarray, field: np.ndarray, ks: np.ndarray, i: int) -> np.ndarray:
    """Robot ``i``'s basis (deg, 4) from its edges ``ks`` and its unit fields ``field`` (2, 4)."""
    others = np.where(e[ks, 0] == i, e[ks, 1], e[ks, 0])
    z = p[i] - p[others]
    Z = (z / np.linalg.norm(z, axis=1)[:, None]).T  # (2, deg)
    if len(ks) == 0 or np.linalg.matrix_rank(Z, tol=1e-9) < 2:
        raise ShapeError(
            f"robot {i + 1}'s neighbour directions do not span the plane, so it cannot follow "
            "an arbitrary shape motion; give it a second, non-collinear neighbour"
        )
    basis: np.ndarray = np.linalg.pinv(Z) @ field
    return basis
