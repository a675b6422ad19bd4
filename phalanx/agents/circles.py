"""The circle detector: the small circles (neighbours' LIDAR housings) in one of a robot's own
scans, in its own body frame. The tracker (:mod:`phalanx.agents.tracker`) matches them to neighbours.

The returns are picked out of the scan with numpy; steps 1-2 run per return in plain
floats when a scan has few (a robot in the open sees a dozen or so, too few to pay for array
calls) and as arrays when walls are in range (:data:`FLOAT_RETURNS`), step 3 per cluster in
floats, and the fit is batched over the clusters with numpy (about 70 us a scan in the open):

1. **Despike.** A return nearer than both adjacent beams by more than a housing's curvature
   allows (plus noise), at a range where a housing would show at least two beams, is a spike (a
   beam that hit another part of a neighbour, the chassis); an isolated return much longer than
   two adjacent beams that agree with each other is a dropout through an object. Both are
   removed and bridged.
2. **Segment.** Consecutive kept beams form a cluster unless the range jumps by more than
   ``jump_m + sensor_radius + jump_fraction * range`` or more than ``max_gap_beams`` beams are
   missing between them. A full 360-degree scan wraps around.
3. **Prefilter.** A cluster is a candidate only if its beam count fits a circle of radius
   ``sensor_radius_m`` at its range (not too few, not too many), its chord is not wider than
   the circle, and it is not a piece of a surface seen at a grazing angle (on the line through
   the returns beside it): walls, furniture and lone chassis spikes go here.
4. **Fit.** Each candidate starts from the circle of the known radius through two of its beams
   that most of its beams agree with (chassis returns inside a housing's cluster are nearer than
   the housing, never behind it, and do not vote), then Gauss-Newton on that circle's inliers,
   batched over clusters; a cluster whose inlier residual is too large is not a small circle.

Frames: every position is [m; the robot's body frame = sensor frame], bearings [rad; body frame],
counter-clockwise from the body x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from phalanx.scenario.agent_config import AgentConfig

_EMPTY2 = np.zeros((0, 2))
_FAR = 1e6  # stands for "no return" when comparing a beam with its neighbours [m]
FLOAT_RETURNS = 48
"""Up to this many returns in a scan, :func:`detect_circles` splits it per return in plain floats,
beyond as arrays (each costs about 0.7 us a return against 30 us a scan; both give the same bits)."""


@dataclass(frozen=True)
class PerceptionParams:
    """Tuning of the scan pipeline. ``from_config`` fills the robot-specific values.

    ``sensor_radius_m`` radius of a neighbour's LIDAR housing [m]; ``min_range_m``/``max_range_m``
    returns outside are ignored [m]; ``jump_m`` + ``jump_fraction`` * range: the range jump that
    separates clusters beyond the housing's own depth [m]; ``max_gap_beams`` missing beams bridged
    inside a cluster; ``extra_beams`` beams tolerated above a circle's expected count;
    ``spike_m`` + ``spike_fraction`` * range: how much nearer than both beams beside it (beyond
    a housing's own curvature) a return must be to count as a spike [m]; ``surface_m`` +
    ``surface_fraction`` * range: a short cluster this close to the line through the returns on
    both sides of it is a piece of a surface [m]; ``inlier_m`` + ``inlier_fraction`` * range: a
    beam this far from the circle is an outlier (twice that when voting for a start) [m];
    ``residual_m`` + ``residual_fraction`` * range: largest RMS inlier residual of a circle [m];
    ``fit_iterations`` Gauss-Newton steps on the inliers of the consensus circle;
    ``validate_m`` + ``validate_speed_m_s`` * (time since last seen): how far from its prediction
    a tracked neighbour may be measured before the measurement waits for confirmation by the
    next scan [m; m/s]; ``velocity_smoothing`` the weight of each new estimate of a neighbour's
    own velocity (from two measurements at most ``velocity_window_s`` [s] apart).
    """

    sensor_radius_m: float = 0.035
    min_range_m: float = 0.05
    max_range_m: float = 6.0
    jump_m: float = 0.03
    jump_fraction: float = 0.01
    max_gap_beams: int = 1
    extra_beams: int = 2
    spike_m: float = 0.003
    spike_fraction: float = 0.006
    validate_m: float = 0.02
    validate_speed_m_s: float = 0.05
    velocity_smoothing: float = 0.3
    velocity_window_s: float = 1.0
    surface_m: float = 0.01
    surface_fraction: float = 0.005
    inlier_m: float = 0.003
    inlier_fraction: float = 0.005
    residual_m: float = 0.003
    residual_fraction: float = 0.004
    fit_iterations: int = 2

    @classmethod
    def from_config(cls, config: AgentConfig, **overrides: Any) -> PerceptionParams:
        """Defaults with the robot's housing radius and maximum range."""
        return cls(sensor_radius_m=config.sensor_radius_m, max_range_m=config.max_range_m, **overrides)

    def __post_init__(self) -> None:
        if not self.sensor_radius_m > 0:
            raise ValueError(f"sensor_radius_m {self.sensor_radius_m!r} must be a positive radius in metres")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(f"min_range_m {self.min_range_m!r} must be in [0, max_range_m={self.max_range_m!r})")
        if self.max_gap_beams < 0 or self.extra_beams < 0 or self.fit_iterations < 1:
            raise ValueError("max_gap_beams and extra_beams must be >= 0 and fit_iterations >= 1")


@dataclass(frozen=True, eq=False)
class Circles:
    """Small circles found in one scan: ``centers`` (m, 2) [m; body frame], ``rho`` (m,) centre
    distances [m], ``beams`` (m,) beams per circle, ``residual`` (m,) RMS inlier residual [m]."""

    centers: np.ndarray
    rho: np.ndarray
    beams: np.ndarray
    residual: np.ndarray

    def __len__(self) -> int:
        return len(self.rho)


NO_CIRCLES = Circles(_EMPTY2, np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0))
_FIVE = np.arange(5)[:, None]  # offsets of the five normal-equation sums in one bincount


class ScanGeometry:
    """Beam directions of a scan layout: ``cos``/``sin`` (beams,) (and as lists, ``cos_list``/``sin_list``),
    ``full_circle``, ``increment`` [rad]."""

    __slots__ = ("key", "cos", "sin", "cos_list", "sin_list", "full_circle", "increment", "beams")

    def __init__(self, angle_min: float, angle_increment: float, beams: int):
        if not (math.isfinite(angle_min) and math.isfinite(angle_increment) and angle_increment > 0 and beams > 0):
            raise ValueError(
                f"scan layout angle_min={angle_min!r}, angle_increment={angle_increment!r}, beams={beams}: "
                "need finite angles, a positive increment and at least one beam"
            )
        self.key = (angle_min, angle_increment, beams)
        a = angle_min + angle_increment * np.arange(beams)
        self.cos = np.cos(a)
        self.sin = np.sin(a)
        self.cos_list: list[float] = self.cos.tolist()  # the same values, for per-beam arithmetic
        self.sin_list: list[float] = self.sin.tolist()
        self.increment = float(angle_increment)
        self.beams = int(beams)
        self.full_circle = abs(beams * angle_increment - 2 * math.pi) < 0.5 * angle_increment


def _split_floats(
    r: np.ndarray, valid: np.ndarray, geometry: ScanGeometry, params: PerceptionParams
) -> tuple[list[int], list[float], list[int], list[int]] | None:
    """Steps 1 and 2 of :func:`detect_circles` per return, in plain floats: the kept beams, their
    ranges [m], ``gaps[k]`` (beams from kept beam k to the next, cyclically) and the breaks
    (the last kept beam of each cluster), starting with a cluster that does not wrap around the
    scan's seam; None if nothing is left or one contour closes all around."""
    R = params.sensor_radius_m
    n = geometry.beams
    full = geometry.full_circle
    inc = geometry.increment
    vi = valid.nonzero()[0]
    nv = len(vi)
    il: list[int] = vi.tolist()
    rl: list[float] = r[vi].tolist()

    # 1. spikes and dropouts: compare each return with both beams beside it (no return there:
    # far; wrapping on a full circle)
    jump_k = params.jump_m + R
    curve_k = R * R
    # a housing at range r shows >= 2 beams when 2 asin(R / (r + R)) >= 2 increments; there a
    # beam is nearer than both beside it by at most the housing's curvature over one beam
    # spacing (plus noise), and a beam nearer than that is a chassis return
    spike_range = R / math.sin(min(inc, math.pi / 2)) - R
    last = n - 1
    wrap_prev = rl[-1] if full and il[-1] == last else _FAR
    wrap_next = rl[0] if full and il[0] == 0 else _FAR
    idx: list[int] = []  # the kept beams, their ranges [m] and range-jump thresholds [m]
    rk: list[float] = []
    jk: list[float] = []
    prev_i, prev_r = -2, _FAR
    for k in range(nv):
        i = il[k]
        ri = rl[k]
        dp = (prev_r if prev_i == i - 1 else wrap_prev if i == 0 else _FAR) - ri
        if k + 1 < nv:
            dn = (rl[k + 1] if il[k + 1] == i + 1 else _FAR) - ri
        else:
            dn = (wrap_next if i == last else _FAR) - ri
        prev_i, prev_r = i, ri
        jump = params.jump_fraction * ri + jump_k
        spacing = min(ri * inc, R)
        curve = R - math.sqrt(curve_k - spacing * spacing) + (params.spike_m + params.spike_fraction * ri)
        short = min(dp, dn) > curve and ri < spike_range
        if short or (max(dp, dn) < -jump and abs(dp - dn) < jump):
            continue
        idx.append(i)
        rk.append(ri)
        jk.append(jump)
    L = len(idx)
    if L == 0:
        return None

    # 2. segmentation: a break after kept beam k unless it and beam k + 1 (cyclically) are one
    # object; gaps[k] joins them (a partial scan's two ends are not neighbours)
    max_step = params.max_gap_beams + 1
    gaps = [idx[k + 1] - idx[k] for k in range(L - 1)]
    gaps.append(idx[0] + n - idx[-1] if full else n)
    brk = []
    for k in range(L):
        k1 = k + 1 if k + 1 < L else 0
        if not (gaps[k] <= max_step and abs(rk[k1] - rk[k]) <= min(jk[k1], jk[k])):
            brk.append(k)
    if not brk:
        return None  # one closed contour all around: a room, not a neighbour
    if brk[-1] != L - 1:  # the last cluster wraps around the scan's seam: start the sequence with it
        shift = brk[-1] + 1
        idx, rk, gaps = idx[shift:] + idx[:shift], rk[shift:] + rk[:shift], gaps[shift:] + gaps[:shift]
        brk = [b - shift + L for b in brk]

    return idx, rk, gaps, brk


def _split_arrays(
    r: np.ndarray, valid: np.ndarray, geometry: ScanGeometry, params: PerceptionParams
) -> tuple[list[int], list[float], list[int], list[int]] | None:
    """:func:`_split_floats` vectorised over the beams, for scans with many returns (walls in range)."""
    R = params.sensor_radius_m
    n = geometry.beams
    full = geometry.full_circle
    valid = valid.copy()
    jump = params.jump_fraction * r
    jump += params.jump_m + R

    # 1. spikes and dropouts: compare each beam with both neighbours (wrapping on a full circle)
    buf = np.empty(n + 2)
    rv = buf[1:-1]
    np.copyto(rv, _FAR)
    np.copyto(rv, r, where=valid)
    buf[0] = rv[-1] if full else _FAR
    buf[-1] = rv[0] if full else _FAR
    dp = buf[:-2] - r
    dn = buf[2:] - r
    spike_range = R / math.sin(min(geometry.increment, math.pi / 2)) - R
    spacing = np.minimum(r * geometry.increment, R)
    curve = R - np.sqrt(R * R - spacing * spacing)
    curve += params.spike_m + params.spike_fraction * r
    short = (np.minimum(dp, dn) > curve) & (r < spike_range)
    long_ = (np.maximum(dp, dn) < -jump) & (np.abs(dp - dn) < jump)
    short |= long_
    valid &= ~short
    idx = np.flatnonzero(valid)
    L = len(idx)
    if L == 0:
        return None

    # 2. segmentation: link[i] says beams idx[i] and idx[i + 1] (cyclically) are one object
    rk = r[idx]
    jk = jump[idx]
    gaps = np.empty(L, dtype=np.int64)
    np.subtract(idx[1:], idx[:-1], out=gaps[:-1])
    gaps[-1] = idx[0] + n - idx[-1] if full else n  # a partial scan's two ends are not neighbours
    steps = np.empty(L)
    np.subtract(rk[1:], rk[:-1], out=steps[:-1])
    steps[-1] = rk[0] - rk[-1]
    thr = np.empty(L)
    np.minimum(jk[1:], jk[:-1], out=thr[:-1])
    thr[-1] = min(jk[0], jk[-1])
    link = (gaps <= params.max_gap_beams + 1) & (np.abs(steps) <= thr)
    brk = np.flatnonzero(~link)
    if len(brk) == 0:
        return None  # one closed contour all around: a room, not a neighbour
    if link[-1]:  # the last cluster wraps around the scan's seam: start the sequence with it
        shift = int(brk[-1]) + 1
        order = np.arange(shift, shift + L) % L
        idx, rk, gaps = idx[order], rk[order], gaps[order]
        brk = brk - shift + L
    return idx.tolist(), rk.tolist(), gaps.tolist(), brk.tolist()


def detect_circles(  # noqa: C901 - one vectorised pass over the scan (segment, split, fit, gate); tests/agents/perception_reference.py holds it to a plain reference
    ranges: np.ndarray,
    geometry: ScanGeometry,
    params: PerceptionParams,
    near: np.ndarray | None = None,
    near_radius_m: float = math.inf,
) -> Circles:
    """Every cluster of ``ranges`` (beams,) [m] that is a circle of radius ``params.sensor_radius_m``.

    ``near`` (k, 2) [m; body frame] with ``near_radius_m`` [m]: fit only clusters whose rough
    centre lies within that distance of one of these points (saves work; None fits all).
    Returns the circles in beam order (from the first cluster that does not wrap around).
    """
    R = params.sensor_radius_m
    n = geometry.beams
    r = np.asarray(ranges, dtype=float)
    if r.shape != (n,):
        raise ValueError(f"ranges has shape {r.shape}, expected ({n},) for this scan layout")
    inc = geometry.increment
    valid = (r >= params.min_range_m) & (r <= params.max_range_m)
    nv = int(np.count_nonzero(valid))
    if nv == 0:
        return NO_CIRCLES
    # Steps 1 and 2 per return in plain floats when there are few returns (a robot in the open sees
    # a dozen or so); with walls in range (hundreds) as arrays: the same IEEE operations either way.
    split = (
        _split_floats(r, valid, geometry, params) if nv <= FLOAT_RETURNS else _split_arrays(r, valid, geometry, params)
    )
    if split is None:
        return NO_CIRCLES
    idx, rk, gaps, brk = split
    L = len(idx)
    cos, sin = geometry.cos_list, geometry.sin_list
    max_step = params.max_gap_beams + 1

    # 3. prefilter: the beam count of a circle of radius R at this range, near a track, not a surface
    beams_per_rad = 2.0 / inc
    if near is not None:
        anchors: list[list[float]] = np.asarray(near, dtype=float).reshape(-1, 2).tolist()
        near_limit = near_radius_m + 2.0 * R
    sel: list[tuple[int, int]] = []  # (first, last) kept beam of each candidate
    end = -1
    for e in brk:
        s, end = end + 1, e
        count = e - s + 1
        rmin = min(rk[s : e + 1])
        expected = math.asin(min(1.0, R / (rmin + R))) * beams_per_rad
        if count > math.ceil(expected) + params.extra_beams or count < max(1.0, math.floor(expected) - 1.0):
            continue
        if near is not None:
            mid = idx[(s + e) // 2]
            dist = rmin + R
            gx, gy = dist * cos[mid], dist * sin[mid]
            if not min((math.hypot(gx - ax, gy - ay) for ax, ay in anchors), default=math.inf) <= near_limit:
                continue
        # a surface seen at a grazing angle breaks into short pieces by range jumps; a piece lies on
        # the line through the returns right beside it (before and after, or two on one side),
        # a housing stands out of it
        before, after = (s - 1) % L, (e + 1) % L
        near_b, near_a = gaps[before] <= max_step, gaps[e] <= max_step
        lines = []
        if near_b and near_a:
            lines.append((before, after))
        if near_b and gaps[before - 1] <= max_step:
            lines.append(((before - 1) % L, before))
        if near_a and gaps[after] <= max_step:
            lines.append((after, (after + 1) % L))
        if lines:
            tol = params.surface_m + params.surface_fraction * rmin
            x0, y0, x1, y1 = rk[s] * cos[idx[s]], rk[s] * sin[idx[s]], rk[e] * cos[idx[e]], rk[e] * sin[idx[e]]
            on_line = False
            for a, b in lines:
                px, py = rk[a] * cos[idx[a]], rk[a] * sin[idx[a]]
                lx, ly = rk[b] * cos[idx[b]] - px, rk[b] * sin[idx[b]] - py
                off = max(abs(lx * (y0 - py) - ly * (x0 - px)), abs(lx * (y1 - py) - ly * (x1 - px)))
                on_line = on_line or off <= tol * max(math.hypot(lx, ly), 1e-9)
            if on_line:
                continue
        sel.append((s, e))
    m = len(sel)
    if m == 0:
        return NO_CIRCLES

    # 4. known-radius circle fit, batched over the m candidates (beams labelled g = 0..m-1);
    # sums run in beam order, as a bincount's do
    gl: list[int] = []
    bxl: list[float] = []
    byl: list[float] = []
    brl: list[float] = []
    lens: list[int] = []
    cx: list[float] = []
    cy: list[float] = []
    for c, (s, e) in enumerate(sel):
        lens.append(e - s + 1)
        sx = sy = 0.0
        for p in range(s, e + 1):
            x, y = rk[p] * cos[idx[p]], rk[p] * sin[idx[p]]
            gl.append(c)
            brl.append(rk[p])
            bxl.append(x)
            byl.append(y)
            sx += x
            sy += y
        cx.append(sx / (e - s + 1))
        cy.append(sy / (e - s + 1))
    B = np.array((bxl, byl))
    g = np.array(gl)
    g5 = (g + _FIVE * m).ravel()
    grow = 0.8 * R
    for c, h in enumerate(np.hypot(cx, cy).tolist()):  # start a little behind the returns' mean
        cx[c] *= 1.0 + grow / h
        cy[c] *= 1.0 + grow / h
    for _ in range(params.fit_iterations):
        cx, cy = _gauss_newton(cx, cy, B, g, g5, None, m, R)
    f = np.hypot(B[0] - np.array(cx)[g], B[1] - np.array(cy)[g]) - R
    fl: list[float] = f.tolist()
    if all(abs(fv) <= params.inlier_m + params.inlier_fraction * rv for fv, rv in zip(fl, brl)):
        wl = [1.0] * len(fl)
    else:  # a beam off the least-squares circle
        cx, cy, fl, wl = _refit(cx, cy, B, g, g5, f, np.array(brl), lens, sel, idx, geometry, params)
    n_in = [0.0] * m
    sq = [0.0] * m
    for c, wv, fv in zip(gl, wl, fl):
        n_in[c] += wv
        sq[c] += wv * fv * fv
    rho = np.hypot(cx, cy).tolist()
    centers, rhos, counts, rmss = [], [], [], []
    p = 0
    for c in range(m):
        x, y, d = cx[c], cy[c], rho[c]
        if lens[c] == 1:
            # one beam cannot tell where across the housing it hit: its offset is uniform over the
            # diameter, so the centre is on average (pi / 4) R behind the return, not R
            shrink = (brl[p] + 0.25 * math.pi * R) / d
            x, y, d = x * shrink, y * shrink, d * shrink
        p += lens[c]
        rms = math.sqrt(sq[c] / max(n_in[c], 1.0))
        ok = n_in[c] >= max(1.0, 0.5 * lens[c]) and rms <= params.residual_m + params.residual_fraction * d
        if ok and d - R >= params.min_range_m:
            centers.append((x, y))
            rhos.append(d)
            counts.append(lens[c])
            rmss.append(rms)
    if not rhos:
        return NO_CIRCLES
    return Circles(np.array(centers), np.array(rhos), np.array(counts, dtype=np.int64), np.array(rmss))


def _refit(
    cx: list[float],
    cy: list[float],
    B: np.ndarray,
    g: np.ndarray,
    g5: np.ndarray,
    f: np.ndarray,
    br: np.ndarray,
    lens: list[int],
    sel: list[tuple[int, int]],
    idx: list[int],
    geometry: ScanGeometry,
    params: PerceptionParams,
) -> tuple[list[float], list[float], list[float], list[float]]:
    """Restart the clusters with a beam off the circle ``f`` (N,) [m] from the consensus circle
    (robust to chassis returns), then refit every cluster on its inliers.

    Returns the centres (m,) [m], the residuals (N,) [m] and the inlier weights (N,)."""
    R = params.sensor_radius_m
    m = len(lens)
    counts = np.array(lens)
    first = np.cumsum(counts) - counts
    tol = params.inlier_m + params.inlier_fraction * br
    w = (np.abs(f) <= tol).astype(float)
    redo = (np.bincount(g, 1.0 - w, m) > 0) & (counts >= 3)
    if redo.any():
        beam = np.array([idx[p] for s, e in sel for p in range(s, e + 1)])
        ccx, ccy, w = _consensus(
            B[0],
            B[1],
            br,
            geometry.cos[beam],
            geometry.sin[beam],
            g,
            first,
            counts,
            2.0 * tol,
            R,
            np.array(cx),
            np.array(cy),
            w,
            redo,
        )
        cx, cy = _gauss_newton(ccx.tolist(), ccy.tolist(), B, g, g5, w, m, R)
        # the inliers of the refined circle (a two-beam hypothesis is noisier than the fit)
        f = np.hypot(B[0] - np.array(cx)[g], B[1] - np.array(cy)[g]) - R
        w = np.where(redo[g], np.abs(f) <= tol, w)
    for _ in range(params.fit_iterations):
        cx, cy = _gauss_newton(cx, cy, B, g, g5, w, m, R)
    f = np.hypot(B[0] - np.array(cx)[g], B[1] - np.array(cy)[g]) - R
    return cx, cy, f.tolist(), w.tolist()


def _consensus(
    bx: np.ndarray,
    by: np.ndarray,
    br: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    g: np.ndarray,
    first: np.ndarray,
    lens: np.ndarray,
    tol: np.ndarray,
    R: float,
    cx: np.ndarray,
    cy: np.ndarray,
    w: np.ndarray,
    redo: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust start for the clusters ``redo`` (m,): the circle through two of a cluster's beams
    that most of its beams agree with.

    Hypotheses are the circles of radius ``R`` through beams ``(k, k + 1)`` and ``(k, k + 2)``
    of a cluster, centred on the far side of the chord. A beam agrees when its range is within
    ``tol`` of where it would hit the circle; a beam that would have to pass through the
    circle's front to reach its return is impossible and counts against the hypothesis, while a
    return in front of the circle (a chassis spike) or beside it is only an outlier. Of equal
    hypotheses the farther wins (spikes pull circles forward).

    Returns the centres ``cx, cy`` (m,) [m] and inlier weights ``w`` (N,), replaced for the
    clusters in ``redo`` (each of which must have at least two beams).
    """
    cx, cy, w = cx.copy(), cy.copy(), w.copy()
    want = redo[g]
    k1 = np.flatnonzero((g[1:] == g[:-1]) & want[1:])
    k2 = np.flatnonzero((g[2:] == g[:-2]) & want[2:])
    ha = np.concatenate((k1, k2))
    hb = np.concatenate((k1 + 1, k2 + 2))
    order = np.argsort(ha, kind="stable")  # hypotheses grouped by cluster
    ha, hb = ha[order], hb[order]
    hc = g[ha]
    mx = 0.5 * (bx[ha] + bx[hb])
    my = 0.5 * (by[ha] + by[hb])
    dx = bx[hb] - bx[ha]
    dy = by[hb] - by[ha]
    chord = np.maximum(np.hypot(dx, dy), 1e-12)
    depth = np.sqrt(np.maximum(R * R - 0.25 * chord * chord, 0.0)) / chord
    side = np.where(dy * mx - dx * my > 0, 1.0, -1.0)  # the normal pointing away from the robot
    hx = mx + side * dy * depth
    hy = my - side * dx * depth
    # every beam of the hypothesis' cluster against it
    nb = lens[hc]
    total = int(nb.sum())
    eh = np.repeat(np.arange(len(ha)), nb)
    ej = np.repeat(first[hc] - (np.cumsum(nb) - nb), nb) + np.arange(total)
    cxe, cye = hx[eh], hy[eh]
    t = ux[ej] * cxe + uy[ej] * cye
    disc = R * R - (cxe * cxe + cye * cye - t * t)
    hit = disc >= 0.0
    err = br[ej] - (t - np.sqrt(np.maximum(disc, 0.0)))
    te = tol[ej]
    agree = hit & (np.abs(err) <= te)
    score = np.bincount(eh, agree - 2.0 * (hit & (err > te)), len(ha))
    # the best hypothesis of each cluster
    ranked = np.lexsort((-(hx * hx + hy * hy), -score, hc))  # equals: the farther (spikes pull forward)
    hr = hc[ranked]
    lead = np.empty(len(ranked), dtype=bool)
    lead[0] = True
    np.not_equal(hr[1:], hr[:-1], out=lead[1:])
    best = ranked[lead]
    clusters = hc[best]
    cx[clusters] = hx[best]
    cy[clusters] = hy[best]
    is_best = np.zeros(len(ha), dtype=bool)
    is_best[best] = True
    rows = is_best[eh]
    w[want] = 0.0
    w[ej[rows]] = agree[rows]
    return cx, cy, w


def _gauss_newton(
    cx: list[float],
    cy: list[float],
    B: np.ndarray,
    g: np.ndarray,
    g5: np.ndarray,
    w: np.ndarray | None,
    m: int,
    R: float,
) -> tuple[list[float], list[float]]:
    """One Gauss-Newton step of ``min sum w (|p - c| - R)^2`` for each cluster's centre ``c``.

    ``cx, cy`` (m,) the centres [m], ``B`` (2, N) the beams' returns [m], ``g`` (N,) their
    clusters; ``g5`` stacks ``g`` five times (offset by m) so one bincount sums the normal
    equations. Returns the new centres. ``w`` (N,) None: all 1.
    """
    D = np.array((cx, cy))[:, g] - B
    dist = np.hypot(D[0], D[1])
    f = dist - R
    U = D / dist
    W = U if w is None else U * w
    terms = np.empty((5, len(g)))
    np.multiply(W[0], U, out=terms[0:2])
    np.multiply(W[1], U[1], out=terms[2])
    np.multiply(W, f, out=terms[3:5])
    sums: list[float] = np.bincount(g5, terms.ravel(), 5 * m).tolist()  # float64 sums (weighted bincount)
    nx, ny = [], []
    for c in range(m):  # the 2 x 2 normal equations of each cluster
        sxx, sxy, syy, rx, ry = sums[c], sums[m + c], sums[2 * m + c], sums[3 * m + c], sums[4 * m + c]
        lam = 1e-6 * (sxx + syy) + 1e-12  # keeps a one-beam cluster on its beam
        sxx += lam
        syy += lam
        det = sxx * syy - sxy * sxy
        nx.append(cx[c] - (syy * rx - sxy * ry) / det)
        ny.append(cy[c] - (sxx * ry - sxy * rx) / det)
    return nx, ny
