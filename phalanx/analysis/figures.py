"""Figures of a recorded run, in the style of the paper's plots. This module only draws.

Every curve comes from the :class:`phalanx.recording.Recording` arrays or from the data
functions of :mod:`phalanx.analysis.report`. Figures are drawn with matplotlib's object API on
the Agg canvas (no pyplot, no global backend change), so it runs headless and in threads.

:func:`make_figures` returns the figures by name; :func:`write_figures` saves them as PNG, PDF
or SVG at a chosen resolution:

- ``errors_tail`` / ``errors_head``: each edge's error e_k as measured by its positive (tail)
  end and by its negative (head) end, against time;
- ``speeds``: every robot's true speed, with the commanded centroid speed;
- ``muhat``: each estimated edge's estimate with its true discrepancy (dashed), and below the
  estimate minus the truth (for an edge estimated at both ends: tail's minus head's);
- ``shape_error``: true distance minus desired distance per edge with the settling band, over
  the whole run and from settling on (linear mm axes);
- ``trajectories``: true paths, the shape at the start and at the end, the centroid's path and
  the path the commands alone would have given it, obstacles;
- ``centroid_drift``: the centroid's displacement since settling, what the commands moved it
  by, and their difference (the drift);
- ``motion``: commanded and measured centroid velocity and rotation rate against time.

Colours: one per robot or per edge from a perceptual colormap (viridis). Up to
:data:`LEGEND_MAX` series get a legend; more get a colourbar naming them instead.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from phalanx.analysis import report as rpt
from phalanx.errors import InputError
from phalanx.recording.model import Recording
from phalanx.scenario.schema import CircleObstacle, RectangleObstacle, Scenario, WallObstacle

DPI = 150
FORMATS = ("png", "pdf", "svg")
SIZE = (7.5, 4.2)
LEGEND_MAX = 8
SERIES = "series"  # gid of the per-robot / per-edge lines that a colourbar names when there are many
NAMES = ("errors_tail", "errors_head", "speeds", "muhat", "shape_error", "trajectories", "centroid_drift", "motion")


def _figure(size: tuple[float, float] = SIZE, rows: int = 1, sharex: bool = True) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def _colors(count: int) -> list[Any]:
    """``count`` colours spread over viridis (its yellow end left out: too light on white)."""
    cmap = colormaps["viridis"]
    if count <= 1:
        return [cmap(0.0)]
    return [cmap(0.88 * k / (count - 1)) for k in range(count)]


def _key(fig: Figure, axes: list[Axes], labels: list[str], title: str) -> None:
    """A colourbar naming ``labels`` (one colour each, as :func:`_colors`) beside ``axes``."""
    n = len(labels)
    cmap = ListedColormap(_colors(n))
    sm = ScalarMappable(norm=BoundaryNorm(np.arange(n + 1) - 0.5, n), cmap=cmap)
    bar = fig.colorbar(sm, ax=axes, pad=0.01, fraction=0.04, aspect=30)
    step = max(1, math.ceil(n / 16))
    ticks = list(range(0, n, step))
    bar.set_ticks(ticks)
    bar.set_ticklabels([labels[k] for k in ticks], fontsize="x-small")
    bar.set_label(title)


def _legend_or_key(
    fig: Figure, ax: Axes, axes: list[Axes], labels: list[str], title: str, extra_handles: bool = False
) -> None:
    """A legend for a few series, a colourbar for many (plus a legend of the other artists)."""
    if len(labels) <= LEGEND_MAX:
        ax.legend(fontsize="small", ncol=2 if len(labels) > 4 else 1)
        return
    _key(fig, axes, labels, title)
    if extra_handles:
        handles = [h for h in ax.get_legend_handles_labels()[0] if h.get_gid() != SERIES]
        if handles:
            ax.legend(handles=handles, fontsize="small")


def _edge_label(edge: tuple[int, int]) -> str:
    return f"{edge[0]}-{edge[1]}"


def _settle_line(ax: Axes, recording: Recording, report: rpt.Report) -> None:
    if report.settling_time_s is not None:
        ax.axvline(recording.truth.t[0] + report.settling_time_s, color="k", ls=":", lw=1.0, label="settled")


def _errors_figure(recording: Recording, side: str) -> Figure:
    scenario = rpt._require(recording)
    fig, (ax,) = _figure()
    colors = _colors(len(scenario.edges))
    labels = []
    for k, (i, j) in enumerate(scenario.edges):
        me, other = (i, j) if side == "tail" else (j, i)
        t, e = rpt.telemetry_column(recording, me, other, "errors")
        labels.append(f"{_edge_label((i, j))} (robot {me})")
        if len(t):
            ax.plot(t, e * 1000, lw=0.9, color=colors[k], label=labels[-1], gid=SERIES)
    ax.axhline(0.0, color="0.5", lw=0.6)
    which = "tail (positive)" if side == "tail" else "head (negative)"
    ax.set_title(f"Distance error $e_k$ as the {which} end of each edge measures it")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error $e_k$ [mm]")
    ax.grid(True, alpha=0.3)
    _legend_or_key(fig, ax, [ax], [_edge_label(e) for e in scenario.edges], "edge")
    return fig


SPEED_WINDOW_S = 1.0
"""The speeds figure averages each robot's velocity over this window [s]: through the floor's
friction a slow robot moves in pulses at the breakaway speed, and its mean motion is what counts."""


def _mean_speeds(t: np.ndarray, velocities: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Times (m,) and speeds (m, n) [m/s] of the velocities (T, n, 2) averaged over ``window_s``
    (a centred running mean over whole samples; the raw speeds when there are too few)."""
    if len(t) < 3:
        return t, np.linalg.norm(velocities, axis=2)
    k = int(round(window_s / float(np.median(np.diff(t)))))
    if k < 2 or k > len(t):
        return t, np.linalg.norm(velocities, axis=2)
    c = np.cumsum(np.concatenate([np.zeros((1,) + velocities.shape[1:]), velocities]), axis=0)
    mean = (c[k:] - c[:-k]) / k
    return t[(k - 1) // 2 : (k - 1) // 2 + len(mean)], np.linalg.norm(mean, axis=2)


def _speeds_figure(recording: Recording) -> Figure:
    fig, (ax,) = _figure()
    truth = recording.truth
    t_mean, speeds = _mean_speeds(truth.t, truth.velocities, SPEED_WINDOW_S)
    colors = _colors(recording.n)
    for idx, r in enumerate(recording.robots):
        ax.plot(t_mean, speeds[:, idx] * 100, lw=0.9, color=colors[idx], label=f"robot {r}", gid=SERIES)
    v_cmd, _omega, _disp = rpt.commanded_centroid_motion(recording)
    ax.plot(truth.t, np.linalg.norm(v_cmd, axis=1) * 100, color="k", ls="--", lw=1.2, label="commanded centroid speed")
    friction = rpt._require(recording).world.friction_deadzone_m_s
    if friction > 0:
        ax.axhline(friction * 100, color="C3", ls=":", lw=1.0, label=f"floor friction ({friction * 100:g} cm/s)")
    ax.set_title(f"Robot speeds (ground truth, {SPEED_WINDOW_S:g} s mean) and the commanded centroid speed")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [cm/s]")
    ax.grid(True, alpha=0.3)
    _legend_or_key(fig, ax, [ax], [str(r) for r in recording.robots], "robot", extra_handles=True)
    return fig


def _estimate_series(
    recording: Recording, edge: tuple[int, int], by: list[int], estimator: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, estimate of mu)`` for one edge: the estimator's, or tail's minus head's (on tail's ticks)."""
    i, j = edge
    if len(by) == 2:
        t, tail = rpt.telemetry_column(recording, i, j, "muhat")
        th, head = rpt.telemetry_column(recording, j, i, "muhat")
        if len(t) == 0 or len(th) < 2:
            return np.zeros(0), np.zeros(0)
        ok = np.isfinite(head)
        return t, tail - np.interp(t, th[ok], head[ok]) if ok.sum() >= 2 else np.full(len(t), np.nan)
    if estimator is None:  # nobody estimates the edge
        return np.zeros(0), np.zeros(0)
    other = j if estimator == i else i
    return rpt.telemetry_column(recording, estimator, other, "muhat")


def _muhat_figure(recording: Recording, report: rpt.Report) -> Figure:
    scenario = rpt._require(recording)
    fig, (ax, ax_err) = _figure((7.5, 6.0), rows=2)
    mu_true = rpt.true_discrepancy(recording)
    roles = rpt.edge_roles(scenario)
    colors = _colors(len(scenario.edges))
    labels, drawn = [], 0
    for k, (edge, (estimator, by, _first, _second)) in enumerate(zip(scenario.edges, roles)):
        if estimator is None:
            continue
        t, mh = _estimate_series(recording, edge, by, estimator)
        who = "both ends" if len(by) == 2 else f"robot {estimator}"
        labels.append(_edge_label(edge))
        if len(t):
            ax.plot(t, mh * 1000, lw=1.0, color=colors[k], label=f"{_edge_label(edge)} by {who}", gid=SERIES)
            ax_err.plot(t, (mh - np.interp(t, recording.truth.t, mu_true[:, k])) * 1000, lw=0.8, color=colors[k])
        ax.plot(recording.truth.t, mu_true[:, k] * 1000, ls="--", lw=0.9, color=colors[k], label="_truth")
        drawn += 1
    ax.set_title("Bias estimates $\\hat\\mu_k$ and the true discrepancies $\\mu_k$ (dashed)")
    ax.set_ylabel("$\\hat\\mu_k$, $\\mu_k$ [mm]")
    ax_err.axhline(0.0, color="0.5", lw=0.6)
    ax_err.set_title(
        f"Estimate minus truth (both-ends edges: tail's minus head's); report: mean of the last "
        f"{report.estimate_window_s:g} s",
        fontsize="small",
    )
    ax_err.set_ylabel("$\\hat\\mu_k - \\mu_k$ [mm]")
    ax_err.set_xlabel("time [s]")
    for a in (ax, ax_err):
        a.grid(True, alpha=0.3)
    if drawn:
        _legend_or_key(fig, ax, [ax, ax_err], labels, "edge")
        t = recording.truth.t
        late = t >= t[0] + 0.5 * (t[-1] - t[0])
        lines = [ln.get_ydata() for ln in ax_err.get_lines()[1:]]
        vals = np.concatenate([np.asarray(y)[np.isfinite(y)] for y in lines]) if lines else np.zeros(0)
        if len(vals) and late.any():
            lim = max(1.0, float(np.percentile(np.abs(vals), 99)) * 1.2)
            ax_err.set_ylim(-lim, lim)
    else:
        ax.text(0.5, 0.5, "no edge is estimated in this run", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlim(recording.truth.t[0], recording.truth.t[-1])
        ax_err.set_visible(False)
        ax.set_xlabel("time [s]")
    return fig


def _shape_error_figure(recording: Recording, report: rpt.Report) -> Figure:
    scenario = rpt._require(recording)
    fig, axes = _figure((7.5, 6.0), rows=2, sharex=False)
    err = rpt.shape_errors(recording) * 1000
    t = recording.truth.t
    tol = report.tolerance_m * 1000
    colors = _colors(len(scenario.edges))
    if report.settling_time_s is not None:
        start = t[0] + report.settling_time_s
    else:
        start = t[0] + 0.5 * (t[-1] - t[0])
    late = t >= start
    for ax, sel, title in (
        (axes[0], slice(None), "whole run"),
        (axes[1], late, "from settling on" if report.settling_time_s is not None else "second half (never settled)"),
    ):
        for k, edge in enumerate(scenario.edges):
            ax.plot(t[sel], err[sel, k], lw=0.9, color=colors[k], label=_edge_label(edge), gid=SERIES)
        ax.axhspan(-tol, tol, color="0.88", zorder=0, label=f"settling band $\\pm${tol:g} mm")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_title(f"True distance minus commanded distance: {title}", fontsize="medium")
        ax.set_ylabel("shape error [mm]")
        ax.grid(True, alpha=0.3)
    _settle_line(axes[0], recording, report)
    axes[1].set_xlabel("time [s]")
    if late.any():
        peak = float(np.max(np.abs(err[late])))
        axes[1].set_ylim(-1.25 * max(peak, tol), 1.25 * max(peak, tol))
    _legend_or_key(fig, axes[0], axes, [_edge_label(e) for e in scenario.edges], "edge", extra_handles=True)
    return fig


def _draw_obstacles(ax: Axes, scenario: Scenario) -> None:
    for ob in scenario.obstacles:
        if isinstance(ob, CircleObstacle):
            ax.add_patch(Circle(ob.center_m, ob.radius_m, color="0.6", alpha=0.6))
        elif isinstance(ob, RectangleObstacle):
            a = math.radians(ob.angle_deg)
            R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            hx, hy = ob.size_m[0] / 2, ob.size_m[1] / 2
            corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ R.T + np.asarray(ob.center_m)
            ax.add_patch(Polygon(corners, closed=True, color="0.6", alpha=0.6))
        elif isinstance(ob, WallObstacle):
            ax.plot([ob.start_m[0], ob.end_m[0]], [ob.start_m[1], ob.end_m[1]], color="0.3", lw=3)


def _trajectories_figure(recording: Recording) -> Figure:
    scenario = rpt._require(recording)
    truth = recording.truth
    fig, (ax,) = _figure((7.0, 7.0))
    _draw_obstacles(ax, scenario)
    e = scenario.edge_index()
    colors = _colors(recording.n)
    for idx in range(recording.n):
        ax.plot(truth.positions[:, idx, 0], truth.positions[:, idx, 1], lw=0.8, color=colors[idx])
    styles: tuple[tuple[int, dict[str, Any], str], ...] = (
        (0, dict(ls="--", color="0.45"), "start"),
        (-1, dict(ls="-", color="k"), "end"),
    )
    for row, style, label in styles:
        p = truth.positions[row]
        for a, b in e:
            ax.plot(p[[a, b], 0], p[[a, b], 1], lw=1.0, **style)
        ax.plot([], [], lw=1.0, label=f"shape at the {label} (t = {truth.t[row]:.1f} s)", **style)
        ax.scatter(p[:, 0], p[:, 1], s=22, c=colors, zorder=3, edgecolors=style["color"], linewidths=0.8)
    c = truth.centroids
    ax.plot(c[:, 0], c[:, 1], color="C3", lw=1.3, label="centroid")
    _v, _w, disp = rpt.commanded_centroid_motion(recording)
    if np.any(disp != 0):
        ax.plot(
            c[0, 0] + disp[:, 0],
            c[0, 1] + disp[:, 1],
            color="C1",
            ls="--",
            lw=1.3,
            label="centroid as commanded (from the start)",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Trajectories (ground truth, world frame)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    if recording.n <= LEGEND_MAX:
        for idx, r in enumerate(recording.robots):
            ax.plot([], [], color=colors[idx], lw=1.5, label=f"robot {r}")
    else:
        _key(fig, [ax], [str(r) for r in recording.robots], "robot")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize="small")
    return fig


def _drift_figure(recording: Recording, report: rpt.Report) -> Figure:
    truth = recording.truth
    c = truth.centroids
    fig, (ax,) = _figure()
    if report.settling_time_s is not None:
        i0 = int(np.searchsorted(truth.t, truth.t[0] + report.settling_time_s - 1e-9))
        ref = "since the formation settled"
        ax.axvline(truth.t[i0], color="k", ls=":", lw=1.0, label=f"settled (t = {truth.t[i0]:.1f} s)")
    else:
        i0 = 0
        ref = "since the start (never settled)"
    _v, _w, disp = rpt.commanded_centroid_motion(recording)
    raw = c - c[i0]
    cmd = disp - disp[i0]
    lines: tuple[tuple[np.ndarray, dict[str, Any], str], ...] = (
        (raw, dict(color="C0", lw=1.2), "centroid displacement (measured)"),
        (cmd, dict(color="C1", lw=1.2, ls="--"), "displacement commanded"),
        (raw - cmd, dict(color="C3", lw=1.4), "drift (measured minus commanded)"),
    )
    for series, style, label in lines:
        d = np.linalg.norm(series, axis=1) * 100
        d[:i0] = np.nan
        ax.plot(truth.t, d, label=label, **style)
    ax.set_title(f"Centroid motion {ref}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [cm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return fig


def _motion_figure(recording: Recording, report: rpt.Report) -> Figure:
    truth = recording.truth
    t = truth.t
    fig, (ax_v, ax_w) = _figure((7.5, 6.0), rows=2)
    v_cmd, omega_cmd, _disp = rpt.commanded_centroid_motion(recording)
    vc = truth.velocities.mean(axis=1)
    _Q, angle = rpt.fitted_frames(recording)
    for k, (name, color) in enumerate((("x", "C0"), ("y", "C2"))):
        ax_v.plot(t, vc[:, k] * 100, color=color, lw=0.9, label=f"measured $v_{name}$")
        ax_v.plot(t, v_cmd[:, k] * 100, color=color, lw=1.3, ls="--", label=f"commanded $v_{name}$")
    omega = np.gradient(angle, t) if len(t) > 2 else np.zeros_like(t)
    width = max(1, int(round(1.0 / max(np.median(np.diff(t)), 1e-9)))) if len(t) > 2 else 1
    if width > 1 and len(omega) > width:
        omega = np.convolve(omega, np.ones(width) / width, mode="same")
    ax_w.plot(t, np.degrees(omega), color="C0", lw=0.9, label="measured (fitted frame, 1 s mean)")
    ax_w.plot(t, np.degrees(omega_cmd), color="C1", lw=1.3, ls="--", label="commanded")
    starts = [t[0] + seg.start_s for seg in report.operator_following]
    for x in starts:
        for a in (ax_v, ax_w):
            a.axvline(x, color="0.6", lw=0.6)
    if starts:  # the operator's commands, named along the top
        top = ax_v.secondary_xaxis("top")
        top.set_xticks(
            starts,
            [seg.label for seg in report.operator_following],
            rotation=35,
            ha="left",
            fontsize="x-small",
            color="0.3",
        )
        top.tick_params(length=0, pad=1)
    ax_v.set_title("Centroid velocity (world frame): measured and commanded")
    ax_v.set_ylabel("velocity [cm/s]")
    ax_w.set_title("Rotation rate of the shape (its own sense)")
    ax_w.set_ylabel("rate [deg/s]")
    ax_w.set_xlabel("time [s]")
    for a in (ax_v, ax_w):
        a.grid(True, alpha=0.3)
        a.legend(fontsize="small", ncol=2)
    return fig


def make_figures(recording: Recording, report: rpt.Report | None = None) -> dict[str, Figure]:
    """Every figure of the run by name (:data:`NAMES` order). Raises
    :class:`phalanx.errors.InputError` if the recording has no scenario or no truth."""
    if report is None:
        report = rpt.compute_report(recording)
    return {
        "errors_tail": _errors_figure(recording, "tail"),
        "errors_head": _errors_figure(recording, "head"),
        "speeds": _speeds_figure(recording),
        "muhat": _muhat_figure(recording, report),
        "shape_error": _shape_error_figure(recording, report),
        "trajectories": _trajectories_figure(recording),
        "centroid_drift": _drift_figure(recording, report),
        "motion": _motion_figure(recording, report),
    }


def write_figures(
    recording: Recording, out_dir: str | Path, report: rpt.Report | None = None, *, fmt: str = "png", dpi: float = DPI
) -> list[Path]:
    """Draw the run's figures into ``out_dir`` (created if needed) as ``fmt`` (png, pdf or svg)
    files at ``dpi`` dots per inch (for PNG; vector formats only use it for embedded images);
    returns their paths.

    ``report`` is computed from ``recording`` when not given. Raises
    :class:`phalanx.errors.InputError` for an unknown format, a resolution that is not
    positive, or a recording without scenario or truth.
    """
    if fmt not in FORMATS:
        raise InputError(f"figure format {fmt!r} is not one of {', '.join(FORMATS)}; pick one")
    if not (isinstance(dpi, (int, float)) and math.isfinite(dpi) and dpi > 0):
        raise InputError(f"figure resolution {dpi!r} dpi must be a positive number; {DPI} is the default")
    figures = make_figures(recording, report)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures.items():
        path = out / f"{name}.{fmt}"
        fig.savefig(path, dpi=dpi, format=fmt)
        paths.append(path)
    return paths
