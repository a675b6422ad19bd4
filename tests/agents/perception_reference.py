"""The array form of :func:`phalanx.agents.circles.detect_circles`, for tests only.

Every step vectorised over all beams and clusters (masks, ``reduceat``, ``bincount``), written
before the pipeline moved its per-return work to plain floats; tests check that both find the
same circles, to the last bit, on scans of every kind (tests/agents/test_perception_reference.py).
The consensus start of the robust refit did not change and is the package's own.
"""

from __future__ import annotations

import math

import numpy as np

from phalanx.agents.circles import _FAR, NO_CIRCLES, Circles, PerceptionParams, ScanGeometry, _consensus


def detect_circles(  # noqa: C901 - a plain reference in straight-line loops on purpose, to hold the vectorised detector to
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
    full = geometry.full_circle
    valid = (r >= params.min_range_m) & (r <= params.max_range_m)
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
    # a housing at range r shows >= 2 beams when 2 asin(R / (r + R)) >= 2 increments; there a
    # beam is nearer than both beside it by at most the housing's curvature over one beam
    # spacing (plus noise), and a beam nearer than that is a chassis return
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
        return NO_CIRCLES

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
    max_step = params.max_gap_beams + 1
    link = (gaps <= max_step) & (np.abs(steps) <= thr)
    brk = np.flatnonzero(~link)
    if len(brk) == 0:
        return NO_CIRCLES  # one closed contour all around: a room, not a neighbour
    if link[-1]:  # the last cluster wraps around the scan's seam: start the sequence with it
        shift = int(brk[-1]) + 1
        order = np.arange(shift, shift + L) % L
        idx, rk, jk, link, gaps = idx[order], rk[order], jk[order], link[order], gaps[order]
        brk = brk - shift + L
        brk[-1] = L - 1
    starts = np.empty(len(brk), dtype=np.int64)
    starts[0] = 0
    starts[1:] = brk[:-1] + 1
    ends = brk
    counts = ends - starts + 1

    # 3. prefilter: the beam count of a circle of radius R at this range, near a track, not a surface
    cos, sin = geometry.cos, geometry.sin
    rmin = np.minimum.reduceat(rk, starts)
    expected = np.minimum(1.0, R / (rmin + R))
    np.arcsin(expected, out=expected)
    expected *= 2.0 / geometry.increment
    i0, i1 = idx[starts], idx[ends]
    r0, r1 = rk[starts], rk[ends]
    x0, y0, x1, y1 = r0 * cos[i0], r0 * sin[i0], r1 * cos[i1], r1 * sin[i1]
    cand = counts <= np.ceil(expected) + params.extra_beams
    cand &= counts >= np.maximum(1.0, np.floor(expected) - 1.0)
    if near is not None:
        near = np.asarray(near, dtype=float).reshape(-1, 2)
        mid = idx[(starts + ends) // 2]
        dist = rmin + R
        gx = dist * cos[mid]
        gy = dist * sin[mid]
        dd = np.min(np.hypot(gx[:, None] - near[:, 0], gy[:, None] - near[:, 1]), axis=1, initial=np.inf)
        cand &= dd <= near_radius_m + 2.0 * R
    sel = np.flatnonzero(cand)
    if len(sel) == 0:
        return NO_CIRCLES
    # a surface seen at a grazing angle breaks into short pieces by range jumps; a piece lies on
    # the line through the returns right beside it (before and after, or two on one side),
    # a housing stands out of it (gaps[j] joins kept beam j to j + 1, cyclically)
    s0, e0 = starts[sel], ends[sel]
    before = (s0 - 1) % L
    after = (e0 + 1) % L
    near_b = gaps[before] <= max_step
    near_a = gaps[e0] <= max_step
    surface_tol = params.surface_m + params.surface_fraction * rmin[sel]
    x0, y0, x1, y1 = x0[sel], y0[sel], x1[sel], y1[sel]
    # the three lines of each candidate, stacked: (before, after), (before-1, before), (after, after+1)
    a = np.concatenate((before, (before - 1) % L, after))
    b = np.concatenate((after, before, (after + 1) % L))
    ok = np.concatenate((near_b & near_a, near_b & (gaps[before - 1] <= max_step), near_a & (gaps[after] <= max_step)))
    if ok.any():
        ia, ib = idx[a], idx[b]
        px, py = rk[a] * cos[ia], rk[a] * sin[ia]
        lx, ly = rk[b] * cos[ib] - px, rk[b] * sin[ib] - py
        x0, y0, x1, y1 = (np.tile(v, 3) for v in (x0, y0, x1, y1))
        off = np.maximum(np.abs(lx * (y0 - py) - ly * (x0 - px)), np.abs(lx * (y1 - py) - ly * (x1 - px)))
        on_line = ok & (off <= np.tile(surface_tol, 3) * np.maximum(np.hypot(lx, ly), 1e-9))
        keep = ~on_line.reshape(3, -1).any(axis=0)
    else:
        keep = np.ones(len(sel), dtype=bool)
    sel = sel[keep]
    m = len(sel)
    if m == 0:
        return NO_CIRCLES

    # 4. known-radius circle fit, batched over the m candidates (beams labelled g = 0..m-1)
    lens = counts[sel]
    total = int(lens.sum())
    first = np.cumsum(lens) - lens
    pos = np.repeat(starts[sel] - first, lens) + np.arange(total)
    g = np.repeat(np.arange(m), lens)
    beam = idx[pos]
    br = rk[pos]
    bx = br * cos[beam]
    by = br * sin[beam]
    cnt = lens.astype(float)
    mx = np.bincount(g, bx, m) / cnt
    my = np.bincount(g, by, m) / cnt
    grow = 1.0 + 0.8 * R / np.hypot(mx, my)
    ccx, ccy = mx * grow, my * grow
    g5 = (g + m * np.arange(5)[:, None]).ravel()
    for _ in range(params.fit_iterations):
        ccx, ccy, _f = _gauss_newton_arrays(ccx, ccy, bx, by, g, g5, None, m, R)
    f = np.hypot(bx - ccx[g], by - ccy[g]) - R
    tol = params.inlier_m + params.inlier_fraction * br
    inlier = np.abs(f) <= tol
    if not inlier.all():
        # a beam off the least-squares circle: restart those clusters from the consensus
        # circle (robust to chassis returns), then refit every cluster on its inliers
        w = inlier.astype(float)
        redo = (np.bincount(g, 1.0 - w, m) > 0) & (lens >= 3)
        if redo.any():
            ccx, ccy, w = _consensus(bx, by, br, cos[beam], sin[beam], g, first, lens, 2.0 * tol, R, ccx, ccy, w, redo)
            ccx, ccy, f = _gauss_newton_arrays(ccx, ccy, bx, by, g, g5, w, m, R)
            # the inliers of the refined circle (a two-beam hypothesis is noisier than the fit)
            f = np.hypot(bx - ccx[g], by - ccy[g]) - R
            w = np.where(redo[g], np.abs(f) <= tol, w)
        for _ in range(params.fit_iterations):
            ccx, ccy, f = _gauss_newton_arrays(ccx, ccy, bx, by, g, g5, w, m, R)
        f = np.hypot(bx - ccx[g], by - ccy[g]) - R
    else:
        w = inlier.astype(float)
    n_in = np.bincount(g, w, m)
    rms = np.sqrt(np.bincount(g, w * f * f, m) / np.maximum(n_in, 1.0))
    rho = np.hypot(ccx, ccy)
    one = lens == 1
    if one.any():
        # one beam cannot tell where across the housing it hit: its offset is uniform over the
        # diameter, so the centre is on average (pi / 4) R behind the return, not R
        shrink = np.where(one, (br[first] + 0.25 * math.pi * R) / rho, 1.0)
        ccx, ccy, rho = ccx * shrink, ccy * shrink, rho * shrink
    ok = (n_in >= np.maximum(1.0, 0.5 * cnt)) & (rms <= params.residual_m + params.residual_fraction * rho)
    ok &= rho - R >= params.min_range_m
    if not ok.all():
        ccx, ccy, rho, rms, lens = ccx[ok], ccy[ok], rho[ok], rms[ok], lens[ok]
    return Circles(np.column_stack((ccx, ccy)), rho, lens.astype(np.int64), rms)


def _gauss_newton_arrays(
    cx: np.ndarray,
    cy: np.ndarray,
    bx: np.ndarray,
    by: np.ndarray,
    g: np.ndarray,
    g5: np.ndarray,
    w: np.ndarray | None,
    m: int,
    R: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss-Newton step of ``min sum w (|p - c| - R)^2`` for each cluster's centre ``c``.

    ``g5`` stacks ``g`` five times (offset by m) so one bincount sums the normal equations.
    Returns the new centres and the residuals ``|p - c| - R`` at the old ones. ``w`` None: all 1.
    """
    dx = cx[g] - bx
    dy = cy[g] - by
    dist = np.hypot(dx, dy)
    f = dist - R
    ux = dx / dist
    uy = dy / dist
    terms = np.empty((5, len(g)))
    wux, wuy = (ux, uy) if w is None else (np.multiply(w, ux, out=terms[3]), np.multiply(w, uy, out=terms[4]))
    np.multiply(wux, ux, out=terms[0])
    np.multiply(wux, uy, out=terms[1])
    np.multiply(wuy, uy, out=terms[2])
    np.multiply(wux, f, out=terms[3])
    np.multiply(wuy, f, out=terms[4])
    sums: np.ndarray = np.bincount(g5, terms.ravel(), 5 * m)  # float64 sums (weighted bincount)
    sxx, sxy, syy, rx, ry = sums.reshape(5, m)
    lam = 1e-6 * (sxx + syy) + 1e-12  # keeps a one-beam cluster on its beam
    sxx += lam
    syy += lam
    det = sxx * syy - sxy * sxy
    return cx - (syy * rx - sxy * ry) / det, cy - (sxx * ry - sxy * rx) / det, f
