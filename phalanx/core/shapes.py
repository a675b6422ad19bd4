"""Desired formation shapes: named ones and shapes from explicit coordinates or distances.

A shape's ``positions`` (n, 2) [m; shape frame] are centred on their centroid; the shape frame
is the body frame in which the operator commands the formation's motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from phalanx.core.graph import as_edges, edge_lengths, is_connected
from phalanx.core.rigidity import is_infinitesimally_rigid, rigidity_matrix
from phalanx.errors import ShapeError

SHAPE_NAMES = ("square", "triangle", "polygon", "lattice")


@dataclass(frozen=True, eq=False)
class Shape:
    """A desired shape: graph ``edges`` (m, 2) and ``positions`` (n, 2) [m; shape frame, centroid at 0]."""

    name: str
    positions: np.ndarray
    edges: np.ndarray

    @property
    def n(self) -> int:
        return len(self.positions)

    @property
    def distances(self) -> np.ndarray:
        """Desired distances ``d_k`` (m,) [m]."""
        return edge_lengths(self.edges, self.positions)


def _centred(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    centred: np.ndarray = p - p.mean(axis=0)
    return centred


def square(side: float = 1.0) -> Shape:
    """The paper's square with one diagonal: robots 1..4 at the corners, edges 1-2, 2-3, 2-4, 1-4, 3-4.

    Robot 1 at the lower left, 2 lower right, 3 upper right, 4 upper left; the diagonal is 2-4,
    so robots 1 and 3 are not neighbours (the paper's incidence matrix ``B``).
    """
    p = side * np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    edges = np.array([[0, 1], [1, 2], [1, 3], [0, 3], [2, 3]])
    return Shape("square", _centred(p), edges)


def triangle(side: float = 1.0) -> Shape:
    """Equilateral triangle with sides ``side`` [m]."""
    p = side * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])
    return Shape("triangle", _centred(p), np.array([[0, 1], [1, 2], [0, 2]]))


def polygon(n: int, side: float = 1.0) -> Shape:
    """Regular ``n``-gon with sides ``side`` [m], triangulated as a zig-zag strip (2n - 3 edges).

    The strip (1-2, then each next vertex taken alternately from both ends and joined to the two
    vertices placed just before it) keeps every robot's degree at most 4.
    """
    if n < 3:
        raise ShapeError(f"a polygon needs at least 3 robots, got {n}")
    radius = side / (2 * math.sin(math.pi / n))
    ang = 2 * math.pi * np.arange(n) / n - math.pi / 2 - math.pi / n
    p = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    order = [0, 1]
    lo, hi = n - 1, 2
    take_lo = True
    while len(order) < n:
        if take_lo:
            order.append(lo)
            lo -= 1
        else:
            order.append(hi)
            hi += 1
        take_lo = not take_lo
    edges = {(min(a, b), max(a, b)) for a, b in zip(range(n), list(range(1, n)) + [0])}
    for m in range(2, n):
        for prev in order[max(0, m - 2) : m]:
            a, b = order[m], prev
            edges.add((min(a, b), max(a, b)))
    return Shape(f"polygon{n}", _centred(p), np.array(sorted(edges)))


def lattice(n: int, spacing: float = 1.0) -> Shape:
    """The first ``n`` points of a triangular lattice with ``spacing`` [m], filled row by row.

    Rows hold ``ceil(sqrt(n))`` points, odd rows shifted by half a spacing; every pair of lattice
    neighbours is an edge, so the graph is triangulated (and redundant where n > 3).
    """
    if n < 2:
        raise ShapeError(f"a lattice needs at least 2 robots, got {n}")
    width = max(2, math.ceil(math.sqrt(n)))
    pts: list[tuple[float, float]] = []
    row = 0
    while len(pts) < n:
        for c in range(width):
            if len(pts) == n:
                break
            pts.append((c + 0.5 * (row % 2), row * math.sqrt(3) / 2))
        row += 1
    p = spacing * np.array(pts)
    diff = p[:, None, :] - p[None, :, :]
    dist = np.linalg.norm(diff, axis=2)
    ii, jj = np.nonzero(np.triu(np.abs(dist - spacing) < 1e-6 * spacing, k=1))
    return Shape(f"lattice{n}", _centred(p), np.column_stack([ii, jj]))


def named_shape(name: str, n: int | None = None, side: float = 1.0) -> Shape:
    """A named shape: ``square`` (4), ``triangle`` (3), ``polygon`` (n >= 3), ``lattice`` (n >= 2)."""
    if name == "square":
        return square(side)
    if name == "triangle":
        return triangle(side)
    if name == "polygon":
        return polygon(4 if n is None else n, side)
    if name == "lattice":
        return lattice(4 if n is None else n, side)
    raise ShapeError(f"unknown shape {name!r}; choose one of {', '.join(SHAPE_NAMES)} or give coordinates")


def from_coordinates(positions: npt.ArrayLike, edges: npt.ArrayLike, name: str = "custom") -> Shape:
    """A shape from explicit coordinates (n, 2) [m] and an edge list of indices (m, 2)."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"positions must have shape (n, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ShapeError("positions must be finite numbers")
    e = as_edges(edges, len(p))
    lengths = edge_lengths(e, p)
    if np.any(lengths <= 0):
        k = int(np.flatnonzero(lengths <= 0)[0])
        raise ShapeError(f"edge ({e[k, 0]}, {e[k, 1]}) joins two robots at the same position")
    return Shape(name, _centred(p), e)


def realize(
    edges: npt.ArrayLike, distances: npt.ArrayLike, n: int, rng: np.random.Generator, attempts: int = 20
) -> np.ndarray:
    """Coordinates (n, 2) [m] whose edge lengths equal ``distances``, found by Gauss-Newton from random starts.

    Raises ``ShapeError`` if no realisation matches the distances to within 1e-6 m.
    """
    e = as_edges(edges, n)
    d = np.asarray(distances, dtype=float)
    if d.shape != (len(e),):
        raise ShapeError(f"need one distance per edge: {len(e)} edges, {d.shape[0] if d.ndim else 0} distances")
    if not is_connected(e, n):
        raise ShapeError("the graph is not connected")
    best: tuple[float, np.ndarray] | None = None
    for _ in range(attempts):
        p = rng.normal(scale=float(d.mean()), size=(n, 2))
        for _ in range(200):
            z = p[e[:, 0]] - p[e[:, 1]]
            r = 0.5 * (np.sum(z * z, axis=1) - d * d)
            R = rigidity_matrix(e, p)
            step, *_ = np.linalg.lstsq(R, -r, rcond=None)
            p = p + step.reshape(n, 2)
            if np.max(np.abs(r)) < 1e-14:
                break
        err = float(np.max(np.abs(edge_lengths(e, p) - d)))
        if best is None or err < best[0]:
            best = (err, p)
        if err < 1e-9:
            break
    if best is None or best[0] > 1e-6:
        raise ShapeError(
            f"the distances cannot be realised in the plane (best mismatch {best[0] if best else float('nan'):.3g} m); "
            "check them or give coordinates instead"
        )
    return _centred(best[1])


def check_rigid(shape: Shape) -> None:
    """Raise ``ShapeError`` unless the shape is infinitesimally rigid at its positions."""
    if shape.n >= 2 and not is_infinitesimally_rigid(shape.edges, shape.positions):
        raise ShapeError(
            f"shape {shape.name!r} with {shape.n} robots and {len(shape.edges)} edges is not "
            f"infinitesimally rigid (needs rigidity rank {2 * shape.n - 3}); add edges, e.g. a diagonal"
        )


def fit_shape(positions: np.ndarray, shape: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The rigid fit (rotation, translation; no scaling) of ``shape`` (n, 2) onto ``positions`` (n, 2).

    Returns ``(ghost (n, 2) [m; world], theta [rad], centroid (2,) [m; world])``: ``ghost = R(theta)
    (shape - mean(shape)) + centroid`` minimises the squared distances to ``positions`` (2-D Kabsch).
    """
    p = np.asarray(positions, dtype=float)
    q = np.asarray(shape, dtype=float)
    cp, cq = p.mean(axis=0), q.mean(axis=0)
    a, b = p - cp, q - cq
    theta = math.atan2(float(np.sum(b[:, 0] * a[:, 1] - b[:, 1] * a[:, 0])), float(np.sum(b * a)))
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    return b @ rot.T + cp, theta, cp
