"""Fleet health metrics, each defined once (numpy only, no I/O).

``phalanx up``'s status table (:mod:`phalanx.runtime.status`), the cockpit
(:mod:`phalanx.view.state`) and the report (:mod:`phalanx.analysis.report`) call these
functions, so a word means the same number in all three. docs/ARCHITECTURE.md ("Health
metrics") gives each definition in words.

- **Commanded scale** (:func:`commanded_scale`): the scale the operator commanded at a time,
  the ramp of the newest command heard by then (1 before any command).
- **Shape error** (:func:`shape_errors`, :func:`shape_error`): per edge ``|p_i - p_j| - s d_k``
  [m] from true positions, with ``s`` the commanded scale; the fleet's shape error is the
  largest magnitude over the edges (``inf`` if a distance is not finite).
- **Lost neighbours** (:func:`lost_neighbours`, per neighbour :func:`lost_neighbours_each`): the share of (tick, neighbour) pairs in which
  the robot did not track that neighbour.
- **Telemetry gaps** (:func:`telemetry_gaps`): the share of a robot's ticks whose telemetry
  never arrived (gaps in its tick count; an agent that restarted counts from 0 again).
- **Shape band** (:func:`shape_band_m`): the shape error a healthy formation of ``n`` robots
  stays within: 20 mm for the paper's square and smaller fleets, growing with the square root
  of the fleet's size beyond four robots (a 16-robot lattice: 40 mm). The report's settling
  band and ``phalanx up``'s verdict are this number.
- **Ticks on time** (:func:`ticks_on_time`): a tick is on time when its period (on the robot's
  own clock, since its previous tick) is within :data:`ON_TIME_TOLERANCE` of the nominal period
  ``1 / rate``.

Live consumers apply the share metrics to the last :data:`WINDOW_TICKS` ticks of each robot;
the report applies them to the whole run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from phalanx.core.motion import scale_ramp

ON_TIME_TOLERANCE = 0.5
"""A tick is on time when its period is within this fraction of the nominal period."""

SHAPE_BAND_M = 0.02
"""The shape band [m] of the paper's square (:data:`BAND_ROBOTS` robots) and of any smaller fleet."""

BAND_ROBOTS = 4
"""The fleet size whose band is :data:`SHAPE_BAND_M`; a larger fleet's grows with sqrt(n / this)."""

WINDOW_TICKS = 50
"""Ticks per robot over which the live views compute lost neighbours, gaps and ticks on time (10 s at 5 Hz)."""

ScaleCommand = tuple[float, float, float, float]
"""One operator command as heard: ``(t [s], scale, scale_target, scale_rate [1/s])``."""


def commanded_scale(commands: Sequence[ScaleCommand], t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The commanded scale and its rate [1/s] at times ``t`` [s].

    ``commands`` in time order, each the ramp from ``scale`` toward ``scale_target`` at
    ``scale_rate`` from its time ``t`` (:func:`phalanx.core.motion.scale_ramp`) until the next
    command; before the first command the scale is 1 and its rate 0. The result has ``t``'s shape.
    """
    times = np.asarray(t, dtype=float)
    scale = np.ones_like(times)
    rate = np.zeros_like(times)
    for idx, (t0, s0, target, r) in enumerate(commands):
        t1 = commands[idx + 1][0] if idx + 1 < len(commands) else np.inf
        sel = (times >= t0) & (times < t1)
        scale[sel], rate[sel] = scale_ramp(s0, target, r, times[sel] - t0)
    return scale, rate


def shape_errors(positions: ArrayLike, edges: ArrayLike, distances: ArrayLike, scale: ArrayLike) -> NDArray[np.float64]:
    """Signed shape errors (..., m) [m]: true distance minus ``scale`` times the desired distance.

    ``positions`` (..., n, 2) [m; world frame], ``edges`` (m, 2) robot ids (1-based, as in the
    scenario), ``distances`` (m,) [m] the desired distances at scale 1, ``scale`` the commanded
    scale (a number, or one per leading index of ``positions``).
    """
    p = np.asarray(positions, dtype=float)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2) - 1
    d = np.asarray(distances, dtype=float)
    s = np.asarray(scale, dtype=float)[..., None]
    true = np.linalg.norm(p[..., e[:, 0], :] - p[..., e[:, 1], :], axis=-1)
    return np.asarray(true - s * d, dtype=float)


def shape_error(positions: ArrayLike, edges: ArrayLike, distances: ArrayLike, scale: ArrayLike) -> float:
    """The fleet's shape error [m] at one instant: the largest ``|shape error|`` over the edges.

    ``inf`` when a distance is not finite (a broken truth sample is not a healthy shape); 0 for
    a fleet without edges.
    """
    err = np.abs(shape_errors(positions, edges, distances, scale))
    if err.size == 0:
        return 0.0
    return float(np.max(err)) if np.all(np.isfinite(err)) else float("inf")


def shape_band_m(n_robots: int) -> float:
    """The settling band [m] of a formation of ``n_robots``: ``SHAPE_BAND_M * sqrt(n / 4)``, and
    never less than :data:`SHAPE_BAND_M` (20 mm up to four robots, 30 mm at 9, 40 mm at 16).

    Why it grows: every robot calibrates against its neighbours only, so the residual of each
    bias estimate is handed on along the estimator graph, and a larger lattice has more edges
    that each carry a few of them. Measured in the simulator (paper_static_calibrated, 60 s,
    seeds 1, 2, 3; the largest shape error after 30 s): 3.8-4.4 mm on the square, 14.9-28.5 mm
    on the 16-robot lattice (docs/ARCHITECTURE.md, "Health metrics").
    """
    if n_robots < 1:
        raise ValueError(f"a fleet of {n_robots} robots has no shape band; give at least 1")
    return SHAPE_BAND_M * max(1.0, math.sqrt(n_robots / BAND_ROBOTS))


def lost_neighbours(tracked: ArrayLike) -> float:
    """The share of (tick, neighbour) pairs not tracked, from ``tracked`` (ticks, neighbours) booleans.

    NaN where there is no pair.
    """
    t = np.asarray(tracked, dtype=bool)
    return float(1.0 - np.count_nonzero(t) / t.size) if t.size else float("nan")


def lost_neighbours_each(tracked: ArrayLike) -> NDArray[np.float64]:
    """:func:`lost_neighbours` per neighbour (column of ``tracked``): shape (neighbours,)."""
    t = np.asarray(tracked, dtype=bool).reshape(-1, np.shape(tracked)[-1])
    return np.array([lost_neighbours(t[:, c]) for c in range(t.shape[1])], dtype=float)


def telemetry_gaps(ticks: ArrayLike) -> float:
    """The share of a robot's ticks whose telemetry did not arrive, from the tick counts received.

    ``ticks`` in arrival order (``Telemetry.tick``: 0, 1, 2, ... per agent run). A count lower
    than the one before starts a new run of the agent (it restarted); within each run the ticks
    from its first to its last received count are expected, and each one expected but never
    received is a gap (a duplicate is not a tick received twice). 0 for fewer than two ticks.
    """
    k = np.asarray(ticks, dtype=np.int64)
    if k.size < 2:
        return 0.0
    starts = np.concatenate(([0], np.flatnonzero(np.diff(k) < 0) + 1, [k.size]))
    expected = received = 0
    for a, b in zip(starts[:-1], starts[1:]):
        run = k[a:b]
        expected += int(run.max() - run.min() + 1)
        received += len(np.unique(run))
    return float(1.0 - received / expected)


def ticks_on_time(tick_periods: ArrayLike, rate_hz: float) -> NDArray[np.bool_]:
    """Which ticks were on time: period [s; own clock] within :data:`ON_TIME_TOLERANCE` of ``1 / rate_hz``."""
    nominal = 1.0 / float(rate_hz)
    periods = np.asarray(tick_periods, dtype=float)
    return np.asarray(np.abs(periods - nominal) <= ON_TIME_TOLERANCE * nominal, dtype=bool)
