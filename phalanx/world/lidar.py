"""LIDAR ray casting and the range sensor model: pure, vectorised numpy (no per-beam loops).

Conventions: every array is split into x and y components [m; world frame]. A ray starts at
its sensor position ``(ox, oy)`` and points along the unit vector ``(dx, dy)``. The obstacle
primitives take rays as rows and shapes as columns; a sweep (:func:`cast_pairs`) takes the
(beam, robot) pairs that can hit, each robot at the pose of its beam's time, so one call casts
a whole sweep. Which pairs can hit is decided by :func:`range_cut` (robots beyond it cannot change
a reading) and :func:`beam_windows` (the beams that can enter a disc about a robot), so a
sweep's cost grows with the robots within range, not with the fleet.

What a beam can hit:

- the LIDAR housing of another robot, a circle of radius ``sensor_radius_m`` at its position;
- the chassis of another robot, a ``chassis_length_m`` x ``chassis_width_m`` rectangle centred
  ``chassis_offset_m`` behind the sensor along that robot's heading. The scan plane is above
  it: a beam that crosses a chassis footprint before anything else returns from it only when
  the caller's draw says so (probability ``outlier_probability``: the paper's spikes, when the
  laser "hits other parts of the neighbouring robots"), otherwise it passes over;
- obstacles (circles, rotated rectangles, wall segments), which are always hit.

A robot never sees itself. Distances are along the ray [m]; ``inf`` means no hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from phalanx.scenario.schema import BodySpec, CircleObstacle, LidarSpec, Obstacle, RectangleObstacle, WallObstacle

_TINY = 1e-15


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Static obstacles as arrays [m; world frame].

    ``circles`` (c, 3): centre x, y and radius. ``rectangles`` (q, 6): centre x, y, half length
    and half width along the rectangle's own axes, and the cosine and sine of its angle.
    ``walls`` (w, 4): start x, y and end x, y of each segment.
    """

    circles: np.ndarray
    rectangles: np.ndarray
    walls: np.ndarray

    @property
    def empty(self) -> bool:
        return not (len(self.circles) or len(self.rectangles) or len(self.walls))


def obstacles_from_spec(obstacles: list[Obstacle]) -> Obstacles:
    """Arrays of the scenario's obstacles (``scenario.obstacles``)."""
    circles, rects, walls = [], [], []
    for k, ob in enumerate(obstacles):
        if isinstance(ob, CircleObstacle):
            circles.append((*ob.center_m, ob.radius_m))
        elif isinstance(ob, RectangleObstacle):
            a = math.radians(ob.angle_deg)
            rects.append((*ob.center_m, ob.size_m[0] / 2, ob.size_m[1] / 2, math.cos(a), math.sin(a)))
        elif isinstance(ob, WallObstacle):
            if ob.start_m == ob.end_m:
                raise ValueError(
                    f"obstacles[{k}]: wall from {ob.start_m} to {ob.end_m} has no length; give two different end points"
                )
            walls.append((*ob.start_m, *ob.end_m))
        else:
            raise TypeError(f"obstacles[{k}]: {type(ob).__name__} is not an obstacle type the LIDAR knows")
    return Obstacles(
        np.asarray(circles, dtype=float).reshape(-1, 3),
        np.asarray(rects, dtype=float).reshape(-1, 6),
        np.asarray(walls, dtype=float).reshape(-1, 4),
    )


# ---------------------------------------------------------------- primitive intersections
# Each takes ray components of shape (r, 1) (or broadcastable) and shape parameters of shape
# (r, m) or (m,), and returns the entry distance (r, m) [m], inf where the ray misses or
# starts inside the shape.


def ray_circles(
    ox: np.ndarray,
    oy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    radius: np.ndarray | float,
) -> np.ndarray:
    """Distance along each ray to where it enters each circle (centre ``cx, cy``, ``radius``)."""
    wx = cx - ox
    wy = cy - oy
    along = wx * dx + wy * dy
    across = wx * dy - wy * dx
    disc = radius * radius - across * across
    near = along - np.sqrt(np.maximum(disc, 0.0))
    return np.where((disc >= 0.0) & (near > 0.0), near, np.inf)


def ray_rectangles(
    ox: np.ndarray,
    oy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    half_length: np.ndarray,
    half_width: np.ndarray,
) -> np.ndarray:
    """Distance to where each ray enters each rectangle (slab method).

    The rectangle is centred at ``cx, cy``, its length axis along the unit vector ``ux, uy``
    with half extent ``half_length``, its width axis perpendicular with ``half_width``.
    """
    rx = ox - cx
    ry = oy - cy
    qx = rx * ux + ry * uy
    qy = ry * ux - rx * uy
    ex = dx * ux + dy * uy
    ey = dy * ux - dx * uy
    ex = np.where(np.abs(ex) < _TINY, _TINY, ex)
    ey = np.where(np.abs(ey) < _TINY, _TINY, ey)
    ix = 1.0 / ex
    iy = 1.0 / ey
    ax = (-half_length - qx) * ix
    bx = (half_length - qx) * ix
    ay = (-half_width - qy) * iy
    by = (half_width - qy) * iy
    t_in = np.maximum(np.minimum(ax, bx), np.minimum(ay, by))
    t_out = np.minimum(np.maximum(ax, bx), np.maximum(ay, by))
    return np.where((t_out >= t_in) & (t_in > 0.0), t_in, np.inf)


def ray_segments(
    ox: np.ndarray,
    oy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    x0: np.ndarray,
    y0: np.ndarray,
    x1: np.ndarray,
    y1: np.ndarray,
) -> np.ndarray:
    """Distance along each ray to where it crosses each segment from ``(x0, y0)`` to ``(x1, y1)``."""
    ex = x1 - x0
    ey = y1 - y0
    denom = dx * ey - dy * ex
    safe = np.where(np.abs(denom) < _TINY, _TINY, denom)
    wx = x0 - ox
    wy = y0 - oy
    t = (wx * ey - wy * ex) / safe
    s = (wx * dy - wy * dx) / safe
    ok = (np.abs(denom) >= _TINY) & (t > 0.0) & (s >= 0.0) & (s <= 1.0)
    return np.where(ok, t, np.inf)


def obstacle_ranges(ox: ArrayLike, oy: ArrayLike, dx: ArrayLike, dy: ArrayLike, obstacles: Obstacles) -> np.ndarray:
    """Nearest obstacle hit along each ray (r,) [m], inf if none. Ray components are (r,)."""
    ox, oy, dx, dy = (np.asarray(a, dtype=float).reshape(-1, 1) for a in (ox, oy, dx, dy))
    best = np.full(ox.shape[0], np.inf)
    c = obstacles.circles
    if len(c):
        best = np.minimum(best, ray_circles(ox, oy, dx, dy, c[:, 0], c[:, 1], c[:, 2]).min(axis=1))
    q = obstacles.rectangles
    if len(q):
        best = np.minimum(
            best, ray_rectangles(ox, oy, dx, dy, q[:, 0], q[:, 1], q[:, 4], q[:, 5], q[:, 2], q[:, 3]).min(axis=1)
        )
    w = obstacles.walls
    if len(w):
        best = np.minimum(best, ray_segments(ox, oy, dx, dy, w[:, 0], w[:, 1], w[:, 2], w[:, 3]).min(axis=1))
    return best


# ---------------------------------------------------------------- the LIDAR


def beam_angles(heading: float, beams: int) -> np.ndarray:
    """World-frame angles (b,) [rad] of a sweep's beams: ``heading + b * 2 pi / beams``."""
    if beams < 1:
        raise ValueError(f"beams={beams}: a sweep needs at least one beam")
    return heading + (2.0 * math.pi / beams) * np.arange(beams)


def chassis_reach(body: BodySpec) -> float:
    """Distance [m] from a robot's sensor to the farthest corner of its chassis."""
    return math.hypot(abs(body.chassis_offset_m) + 0.5 * body.chassis_length_m, 0.5 * body.chassis_width_m)


def range_cut(normals: np.ndarray, scale_error: float, bias: float, lidar: LidarSpec) -> float:
    """A true range [m] beyond which every beam of a sweep reads no return (0.0), or inf.

    With the sweep's standard normals ``normals`` (b,) and its sensor's ``scale_error`` and
    ``bias`` [m], :func:`measure` reads more than ``max_range_m`` for every true range beyond
    it: ``r (1 + s) + bias + sigma(r) z`` grows with ``r`` at a rate of at least
    ``1 + s - |z| noise_fraction`` for the most negative draw ``z`` (``sigma(r) <= noise_fraction r +
    noise_floor_m``). Bodies farther than this cannot change the sweep's readings, so the caster
    may leave them out. inf when the noise could outgrow the range (no such range).
    """
    z = max(0.0, -float(np.min(normals, initial=0.0)))
    slope = 1.0 + float(scale_error) - z * lidar.noise_fraction
    if slope <= 0.0:
        return math.inf
    cut = (lidar.max_range_m - float(bias) + z * lidar.noise_floor_m) / slope
    return cut * (1.0 + 1e-9) + 1e-9  # beyond the rounding of measure()'s few operations


def beam_windows(
    ox: float, oy: float, heading: float, beams: int, tx: np.ndarray, ty: np.ndarray, radii: tuple[float, ...]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The beams (b = 0..beams-1, at ``heading + b * 2 pi / beams`` [rad]) that can enter a disc
    of each radius in ``radii`` [m] about each of k targets ``tx, ty`` (k,) [m; world frame] from
    ``ox, oy``.

    Returns one ``(lo, count)`` (k,) per radius: target t's beams are ``(lo[t] + 0..count[t]-1) %
    beams`` (a conservative window, two beams wider on each side than the disc subtends; all
    beams when the sensor is in the disc).
    """
    rx = np.asarray(tx, dtype=float) - ox
    ry = np.asarray(ty, dtype=float) - oy
    d = np.hypot(rx, ry)
    inc = 2.0 * math.pi / beams
    centre = np.mod(np.arctan2(ry, rx) - heading, 2.0 * math.pi) / inc
    out = []
    for radius in radii:
        inside = d <= radius
        half = np.arcsin(np.where(inside, 1.0, radius / np.where(inside, 1.0, d))) / inc + 2.0
        lo = np.floor(centre - half).astype(np.int64)
        count = np.minimum(np.ceil(centre + half).astype(np.int64) - lo + 1, beams)
        out.append((np.mod(np.where(inside, 0, lo), beams), np.where(inside, beams, count)))
    return out


def expand_windows(lo: np.ndarray, count: np.ndarray, beams: int) -> tuple[np.ndarray, np.ndarray]:
    """The (target, beam) pairs (K,), (K,) of :func:`beam_windows`' windows, target by target."""
    total = int(count.sum())
    offset = np.cumsum(count) - count
    target = np.repeat(np.arange(len(count)), count)
    beam = np.mod(np.repeat(lo - offset, count) + np.arange(total), beams)
    return target, beam


def cast_pairs(
    ox: np.ndarray,
    oy: np.ndarray,
    beam_dx: np.ndarray,
    beam_dy: np.ndarray,
    housing: tuple[np.ndarray, np.ndarray, np.ndarray],
    chassis: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None,
    body: BodySpec,
    obstacles: Obstacles,
) -> np.ndarray:
    """True ranges (b,) [m] of one sweep's b beams; inf where nothing is hit.

    ``ox, oy`` (b,) the sensor's position at each beam's time, ``beam_dx, beam_dy`` (b,) the
    beams' unit directions [world frame]. Each test is a (beam, robot) pair, the robot's position
    taken at that beam's time:

    - ``housing = (beam, px, py)`` (K,): the beam against that robot's LIDAR housing (a circle of
      ``sensor_radius_m``); pairs left out are beams that miss it;
    - ``chassis = (beam, px, py, ux, uy)`` (Q,), with the robot's heading unit vector ``ux, uy``:
      the beam against that robot's chassis footprint, for the pairs drawn to return from a
      chassis it crosses first (the caller's draw ``< outlier_probability``); None: none.

    Every pair's arithmetic is elementwise, so a pair gives the same bits whichever other pairs
    are cast beside it.
    """
    b = len(ox)
    best = np.full(b, np.inf)
    beam, px, py = housing
    if len(beam):
        dx, dy = beam_dx[beam], beam_dy[beam]
        wx = px - ox[beam]
        wy = py - oy[beam]
        along = wx * dx + wy * dy
        across = wx * dy - wy * dx
        r = body.sensor_radius_m
        disc = r * r - across * across
        near = along - np.sqrt(np.maximum(disc, 0.0))
        np.minimum.at(best, beam, np.where((disc >= 0.0) & (near > 0.0), near, np.inf))
    if chassis is not None and len(chassis[0]):
        beam, px, py, ux, uy = chassis
        dx, dy = beam_dx[beam], beam_dy[beam]
        kx = px - ox[beam]
        ky = py - oy[beam]
        # each beam's direction in the chassis frame (guarded against a beam along an axis)
        ex = dx * ux + dy * uy
        ey = dy * ux - dx * uy
        ex = np.where(np.abs(ex) < _TINY, _TINY, ex)
        ey = np.where(np.abs(ey) < _TINY, _TINY, ey)
        hx = 0.5 * body.chassis_length_m / np.abs(ex)
        hy = 0.5 * body.chassis_width_m / np.abs(ey)
        # The sensor relative to the chassis centre (offset behind the robot's sensor), in the chassis frame.
        cx = (body.chassis_offset_m - (kx * ux + ky * uy)) * (-1.0 / ex)
        cy = (kx * uy - ky * ux) * (-1.0 / ey)
        t_in = np.maximum(cx - hx, cy - hy)
        t_out = np.minimum(cx + hx, cy + hy)
        np.minimum.at(best, beam, np.where((t_out >= t_in) & (t_in > 0.0), t_in, np.inf))
    if not obstacles.empty:
        best = np.minimum(best, obstacle_ranges(ox, oy, beam_dx, beam_dy, obstacles))
    return best


def measure(
    true_ranges: ArrayLike,
    scale_error: np.ndarray | float,
    bias: np.ndarray | float,
    lidar: LidarSpec,
    normals: np.ndarray,
) -> np.ndarray:
    """The sensor's reading of true ranges (r,) [m]: scale error, bias, noise, range limits.

    ``measured = true * (1 + scale_error) + bias + noise`` with
    ``noise ~ N(0, (noise_fraction * true)^2 + noise_floor_m^2)`` built from the standard
    normals ``normals`` (r,). ``scale_error`` and ``bias`` [m] broadcast against the ranges.
    A reading outside ``[min_range_m, max_range_m]`` or with no hit (inf) is 0.0 (no return).
    """
    true = np.asarray(true_ranges, dtype=float)
    finite = np.isfinite(true)
    r = np.where(finite, true, 0.0)
    sigma = np.sqrt((lidar.noise_fraction * r) ** 2 + lidar.noise_floor_m**2)
    out = r * (1.0 + scale_error) + bias + sigma * normals
    ok = finite & (out >= lidar.min_range_m) & (out <= lidar.max_range_m)
    return np.where(ok, out, 0.0)


def ideal(
    ox: float,
    oy: float,
    heading: float,
    tx: ArrayLike,
    ty: ArrayLike,
    scale_error: float,
    bias: float,
    lidar: LidarSpec,
    range_normals: np.ndarray,
    bearing_normals: np.ndarray,
    bearing_sigma_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The ideal sensor: ranges (k,) [m] and bearings (k,) [rad; body frame, in (-pi, pi]] of k targets.

    ``ox, oy`` the sensor and ``tx, ty`` (k,) the targets [m; world frame], ``heading`` the
    sensor's [rad]. The range model is that of :func:`measure` without occlusion and without
    range limits; the bearing gets Gaussian noise ``bearing_sigma_rad`` [rad] from the standard
    normals ``bearing_normals`` (k,).
    """
    rx = np.asarray(tx, dtype=float) - ox
    ry = np.asarray(ty, dtype=float) - oy
    true = np.hypot(rx, ry)
    sigma = np.sqrt((lidar.noise_fraction * true) ** 2 + lidar.noise_floor_m**2)
    ranges = true * (1.0 + scale_error) + bias + sigma * range_normals
    raw = np.arctan2(ry, rx) - heading + bearing_sigma_rad * bearing_normals
    bearings = np.pi - np.mod(np.pi - raw, 2.0 * np.pi)
    return ranges, bearings
