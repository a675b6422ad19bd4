"""Estimator assignment: which end of each edge estimates its bias discrepancy ``mu_k``.

An assignment is a bool array ``estimates`` (m, 2): ``estimates[k, 0]`` says the tail of edge
``k`` estimates it, ``estimates[k, 1]`` the head. The end that does not estimate *controls* the
edge (it keeps the distance it measures); the estimating end yields to it in steady state.

The paper asks the estimator graph (an arrow from estimator to controller on every edge) to
have no loops. That is necessary but not sufficient: a robot that controls three or more edges
in the plane is over-constrained and the formation settles into a wrong shape with wrong
estimates. The rule enforced here:

1. every edge is estimated by at least one of its ends;
2. the edges estimated by exactly one end form an acyclic estimator graph;
3. every robot controls at most two edges;
4. the edges estimated by exactly one end span an infinitesimally rigid framework (otherwise
   nothing holds the shape in steady state). Edges estimated at both ends are the redundant
   edges of a non-minimal graph.

On a minimally rigid graph this is a leader (controls none), a first follower (controls one)
and followers (control two each), in an order where each robot controls its edges to robots
placed before it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from phalanx.core.graph import as_edges
from phalanx.core.rigidity import is_infinitesimally_rigid
from phalanx.errors import AssignmentError

MAX_CONTROLLED_EDGES = 2


def _edge_name(edges: np.ndarray, k: int) -> str:
    return f"{edges[k][0] + 1}-{edges[k][1] + 1}"


def controlled_edges(edges: npt.ArrayLike, estimates: np.ndarray, n: int) -> list[list[int]]:
    """For each robot, the edges it controls (is an end of and does not estimate)."""
    e = as_edges(edges, n)
    est = np.asarray(estimates, dtype=bool)
    out: list[list[int]] = [[] for _ in range(n)]
    for k, (tail, head) in enumerate(e):
        if not est[k, 0]:
            out[tail].append(k)
        if not est[k, 1]:
            out[head].append(k)
    return out


def _find_cycle(arrows: list[tuple[int, int, int]], n: int) -> list[int] | None:
    """A directed cycle among ``arrows`` (from, to, edge) as a list of edge indices, or None."""
    succ: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    for a, b, k in arrows:
        succ[a].append((b, k))
    state = [0] * n  # 0 new, 1 on stack, 2 done
    path: list[tuple[int, int]] = []

    def visit(v: int) -> list[int] | None:
        state[v] = 1
        for w, k in succ[v]:
            if state[w] == 1:
                ks = [kk for (vv, kk) in path]
                starts = [vv for (vv, kk) in path]
                idx = starts.index(w) if w in starts else len(path)
                return ks[idx:] + [k]
            if state[w] == 0:
                path.append((w, k))
                found = visit(w)
                if found is not None:
                    return found
                path.pop()
        state[v] = 2
        return None

    for v in range(n):
        if state[v] == 0:
            path = [(v, -1)]
            found = visit(v)
            if found is not None:
                return [k for k in found if k >= 0]
    return None


def validate_assignment(edges: npt.ArrayLike, positions: npt.ArrayLike, estimates: np.ndarray) -> None:
    """Raise ``AssignmentError`` naming the robot and the rule it breaks, if the assignment is invalid."""
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = as_edges(edges, n)
    est = np.asarray(estimates, dtype=bool)
    if est.shape != (len(e), 2):
        raise AssignmentError(f"an assignment needs shape ({len(e)}, 2), got {est.shape}")
    for k in range(len(e)):
        if not est[k].any():
            raise AssignmentError(
                f"edge {_edge_name(e, k)} is estimated by neither robot; let robot {e[k, 0] + 1} or {e[k, 1] + 1} estimate it"
            )
    for i, ks in enumerate(controlled_edges(e, est, n)):
        if len(ks) > MAX_CONTROLLED_EDGES:
            names = ", ".join(_edge_name(e, k) for k in ks)
            raise AssignmentError(
                f"robot {i + 1} controls {len(ks)} edges ({names}); a robot may control at most "
                f"{MAX_CONTROLLED_EDGES} in the plane or the formation settles into a wrong shape: "
                f"let robot {i + 1} estimate {len(ks) - MAX_CONTROLLED_EDGES} of them"
            )
    single = [k for k in range(len(e)) if est[k].sum() == 1]
    arrows = []
    for k in single:
        tail, head = int(e[k, 0]), int(e[k, 1])
        arrows.append((tail, head, k) if est[k, 0] else (head, tail, k))
    cycle = _find_cycle(arrows, n)
    if cycle is not None:
        names = ", ".join(_edge_name(e, k) for k in cycle)
        raise AssignmentError(
            f"the estimator graph has a loop through edges {names}; let the other end of one of them estimate it"
        )
    if n >= 2 and not is_infinitesimally_rigid(e[single], p):
        raise AssignmentError(
            "the edges estimated by exactly one robot do not hold the shape rigidly "
            f"({len(single)} such edges, a minimally rigid set needs {2 * n - 3}); "
            "estimate fewer edges at both ends"
        )


def _anchor_quality(p: np.ndarray, v: int, a: int, b: int) -> float:
    ua = p[a] - p[v]
    ub = p[b] - p[v]
    quality: float = abs(ua[0] * ub[1] - ua[1] * ub[0]) / (np.linalg.norm(ua) * np.linalg.norm(ub))
    return quality


def auto_assignment(edges: npt.ArrayLike, positions: npt.ArrayLike) -> np.ndarray:  # noqa: C901 - the leader / first-follower / followers order step by step, as its docstring states it
    """A valid assignment (m, 2) by a leader / first-follower / followers order.

    Each robot after the first two controls two edges to robots placed before it (chosen as the
    least collinear pair); its other edges to earlier robots are redundant and estimated at both
    ends. Raises ``AssignmentError`` if the graph admits no such order.
    """
    p = np.asarray(positions, dtype=float)
    n = len(p)
    e = as_edges(edges, n)
    m = len(e)
    edge_of = {}
    for k, (a, b) in enumerate(e):
        edge_of[(int(a), int(b))] = k
        edge_of[(int(b), int(a))] = k
    adj: list[set[int]] = [set() for _ in range(n)]
    for a, b in e:
        adj[a].add(int(b))
        adj[b].add(int(a))
    if n == 1:
        return np.zeros((0, 2), dtype=bool)
    for k0 in range(m):
        leader, first = int(e[k0, 0]), int(e[k0, 1])
        placed = [leader, first]
        est = np.ones((m, 2), dtype=bool)  # start from "both ends"; controlled ends get cleared
        est[k0, 1 if e[k0, 1] == first else 0] = False
        while len(placed) < n:
            placed_set = set(placed)
            best = None
            for v in range(n):
                if v in placed_set:
                    continue
                anchors = sorted(adj[v] & placed_set)
                for ia in range(len(anchors)):
                    for ib in range(ia + 1, len(anchors)):
                        q = _anchor_quality(p, v, anchors[ia], anchors[ib])
                        if q > 1e-3 and (best is None or q > best[0] + 1e-12):
                            best = (q, v, anchors[ia], anchors[ib])
            if best is None:
                break
            _, v, a, b = best
            for anchor in (a, b):
                k = edge_of[(v, anchor)]
                est[k, 0 if e[k, 0] == v else 1] = False
            placed.append(v)
        if len(placed) == n:
            try:
                validate_assignment(e, p, est)
            except AssignmentError:
                continue
            return est
    raise AssignmentError(
        "this graph admits no valid estimator assignment (no leader / first-follower / followers "
        "order in which every robot controls at most two edges to robots before it); add edges "
        'or set estimators.mode = "off"'
    )


def no_estimators(m: int) -> np.ndarray:
    """The assignment of an uncalibrated run: nobody estimates anything (m, 2)."""
    return np.zeros((m, 2), dtype=bool)
