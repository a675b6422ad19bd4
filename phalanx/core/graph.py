"""Formation graphs: edge lists, incidence matrix, neighbour sets."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from phalanx.errors import ShapeError


def as_edges(edges: npt.ArrayLike, n: int) -> np.ndarray:
    """Validate and return ``edges`` as an int array ``(m, 2)`` of robot indices ``0..n-1``."""
    arr = np.asarray(edges, dtype=np.int64)
    if arr.size == 0:
        return arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ShapeError(f"edges must have shape (m, 2), got {arr.shape}")
    if arr.min() < 0 or arr.max() >= n:
        raise ShapeError(f"edges name robot indices outside 0..{n - 1}: {arr.tolist()}")
    if np.any(arr[:, 0] == arr[:, 1]):
        bad = arr[arr[:, 0] == arr[:, 1]][0]
        raise ShapeError(f"edge ({bad[0]}, {bad[1]}) joins a robot to itself")
    keys = np.sort(arr, axis=1)
    uniq, counts = np.unique(keys, axis=0, return_counts=True)
    if np.any(counts > 1):
        dup = uniq[counts > 1][0]
        raise ShapeError(f"edge ({dup[0]}, {dup[1]}) is listed more than once")
    return arr


def incidence_matrix(edges: npt.ArrayLike, n: int) -> np.ndarray:
    """The paper's incidence matrix ``B`` (n, m): ``+1`` at the tail, ``-1`` at the head of each edge."""
    e = as_edges(edges, n)
    B = np.zeros((n, len(e)))
    k = np.arange(len(e))
    B[e[:, 0], k] = 1.0
    B[e[:, 1], k] = -1.0
    return B


def relative_positions(edges: npt.ArrayLike, positions: npt.ArrayLike) -> np.ndarray:
    """Stacked ``z = (B^T kron I2) p`` as an array ``(m, 2)``: ``z_k = p_tail - p_head``."""
    p = np.asarray(positions, dtype=float)
    e = as_edges(edges, len(p))
    z: np.ndarray = p[e[:, 0]] - p[e[:, 1]]
    return z


def edge_lengths(edges: npt.ArrayLike, positions: npt.ArrayLike) -> np.ndarray:
    """Distances ``||z_k||`` (m,) [m]."""
    lengths: np.ndarray = np.linalg.norm(relative_positions(edges, positions), axis=1)
    return lengths


def neighbors(edges: npt.ArrayLike, n: int) -> list[np.ndarray]:
    """For each robot, the indices of the edges it belongs to, in edge order (a list of int arrays)."""
    e = as_edges(edges, n)
    return [np.flatnonzero((e[:, 0] == i) | (e[:, 1] == i)) for i in range(n)]


def other_end(edges: np.ndarray | list[tuple[int, int]], k: int, i: int) -> int:
    """The robot at the other end of edge ``k`` from robot ``i``."""
    tail, head = int(edges[k][0]), int(edges[k][1])
    if i == tail:
        return head
    if i == head:
        return tail
    raise ValueError(f"robot {i} is not on edge {k} ({tail}, {head})")


def is_connected(edges: npt.ArrayLike, n: int) -> bool:
    """Whether the undirected graph is connected."""
    if n <= 1:
        return True
    e = as_edges(edges, n)
    seen = {0}
    frontier = [0]
    while frontier:
        i = frontier.pop()
        for a, b in e:
            for u, v in ((a, b), (b, a)):
                if u == i and v not in seen:
                    seen.add(int(v))
                    frontier.append(int(v))
    return len(seen) == n
