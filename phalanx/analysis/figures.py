"""Figures of a recorded run, in the style of the paper's plots. This module only draws.

Every curve comes from the :class:`phalanx.recording.Recording` arrays or from the data
functions of :mod:`phalanx.analysis.report`. Figures are drawn with matplotlib's object API on
the Agg canvas (no pyplot, no global backend change), so it runs headless and in threads.

``write_figures(recording, out_dir)`` writes:

- ``errors_tail.png`` / ``errors_head.png``: each edge's error e_k as measured by its positive
  (tail) end and by its negative (head) end, against time;
- ``speeds.png``: every robot's true speed;
- ``muhat.png``: each estimated edge's mu-hat with its true discrepancy (dashed);
- ``shape_error.png``: true distance minus desired distance per edge, with the settling band;
- ``trajectories.png``: true paths, the shape at the start and at the end, obstacles;
- ``centroid_drift.png``: centroid displacement from where the formation settled (or started).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from phalanx.analysis import report as rpt
from phalanx.recording.reader import Recording
from phalanx.scenario import CircleObstacle, RectangleObstacle, WallObstacle

DPI = 120
SIZE = (7.0, 4.0)


def _figure(size=SIZE) -> tuple[Figure, object]:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _colors(count: int) -> list:
    cmap = colormaps["tab10"]
    return [cmap(k % 10) for k in range(count)]


def _edge_label(edge) -> str:
    return f"edge {edge[0]}-{edge[1]}"


def _errors_figure(recording: Recording, side: str, path: Path) -> Path:
    scenario = recording.scenario
    fig, ax = _figure()
    colors = _colors(len(scenario.edges))
    for k, (i, j) in enumerate(scenario.edges):
        me, other = (i, j) if side == "tail" else (j, i)
        t, e = rpt.telemetry_column(recording, me, other, "errors")
        if len(t):
            ax.plot(t, e * 1000, lw=1.0, color=colors[k], label=f"{_edge_label((i, j))} (robot {me})")
    ax.axhline(0.0, color="0.5", lw=0.6)
    which = "positive (tail)" if side == "tail" else "negative (head)"
    ax.set_title(f"Distance errors measured from the {which} side of each edge")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error $e_k$ [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", ncol=2)
    return _save(fig, path)


def _speeds_figure(recording: Recording, path: Path) -> Path:
    fig, ax = _figure()
    truth = recording.truth
    speeds = truth.speeds
    for idx, (r, c) in enumerate(zip(recording.robots, _colors(recording.n))):
        ax.plot(truth.t, speeds[:, idx] * 100, lw=1.0, color=c, label=f"robot {r}")
    ax.set_title("Speed of the robots (ground truth)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [cm/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


def _muhat_figure(recording: Recording, path: Path) -> Path:
    scenario = recording.scenario
    fig, ax = _figure()
    mu_true = rpt.true_discrepancy(recording)
    roles = rpt.edge_roles(scenario)
    colors = _colors(len(scenario.edges))
    drawn = False
    for k, (edge, (estimator, _by, first, second)) in enumerate(zip(scenario.edges, roles)):
        if estimator is None:
            continue
        t, mh = rpt.telemetry_column(recording, first, second, "muhat")
        if len(t):
            ax.plot(t, mh * 1000, lw=1.2, color=colors[k], label=f"{_edge_label(edge)}: $\\hat\\mu$ by robot {estimator}")
        ax.plot(recording.truth.t, mu_true[:, k] * 1000, ls="--", lw=1.0, color=colors[k])
        drawn = True
    ax.set_title("Bias estimates $\\hat\\mu_k$ and the true discrepancy (dashed)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("$\\hat\\mu_k$, $\\mu_k$ [mm]")
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(fontsize="small", ncol=2)
    else:
        ax.text(0.5, 0.5, "no edge is estimated in this run", ha="center", va="center", transform=ax.transAxes)
    return _save(fig, path)


def _shape_error_figure(recording: Recording, report: rpt.Report, path: Path) -> Path:
    scenario = recording.scenario
    fig, ax = _figure()
    err = rpt.shape_errors(recording)
    for k, (edge, c) in enumerate(zip(scenario.edges, _colors(len(scenario.edges)))):
        ax.plot(recording.truth.t, err[:, k] * 1000, lw=1.0, color=c, label=_edge_label(edge))
    tol = report.tolerance_m * 1000
    ax.axhspan(-tol, tol, color="0.85", zorder=0, label=f"$\\pm${tol:.0f} mm")
    if report.settling_time_s is not None:
        ax.axvline(recording.truth.t[0] + report.settling_time_s, color="k", ls=":", lw=1.0, label="settled")
    ax.set_title("True distance minus desired distance")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("shape error [mm]")
    ax.set_yscale("symlog", linthresh=max(tol, 1e-3))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", ncol=2)
    return _save(fig, path)


def _draw_obstacles(ax, scenario) -> None:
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


def _trajectories_figure(recording: Recording, path: Path) -> Path:
    scenario = recording.scenario
    truth = recording.truth
    fig, ax = _figure((6.5, 6.0))
    _draw_obstacles(ax, scenario)
    e = scenario.edge_index()
    colors = _colors(recording.n)
    for idx, r in enumerate(recording.robots):
        ax.plot(truth.positions[:, idx, 0], truth.positions[:, idx, 1], lw=0.9, color=colors[idx], label=f"robot {r}")
    for row, style, label in ((0, dict(ls="--", color="0.4"), "start"), (-1, dict(ls="-", color="k"), "end")):
        p = truth.positions[row]
        for a, b in e:
            ax.plot(p[[a, b], 0], p[[a, b], 1], lw=1.2, **style)
        ax.plot([], [], lw=1.2, label=f"shape at {label} (t = {truth.t[row]:.1f} s)", **style)
        ax.scatter(p[:, 0], p[:, 1], s=25, c=colors[: recording.n], zorder=3, edgecolors=style["color"])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Trajectories (ground truth, world frame)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


def _drift_figure(recording: Recording, report: rpt.Report, path: Path) -> Path:
    truth = recording.truth
    c = truth.centroids
    fig, ax = _figure()
    if report.settling_time_s is not None:
        i0 = int(np.searchsorted(truth.t, truth.t[0] + report.settling_time_s - 1e-9))
        ref = "where the formation settled"
        ax.axvline(truth.t[i0], color="k", ls=":", lw=1.0, label=f"settled (t = {truth.t[i0]:.1f} s)")
    else:
        i0 = 0
        ref = "the start (never settled)"
    d = np.linalg.norm(c - c[i0], axis=1)
    d[: i0] = np.nan
    ax.plot(truth.t, d * 100, color="C0", lw=1.2, label="centroid displacement")
    ax.set_title(f"Centroid drift from {ref}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("displacement [cm]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


def write_figures(recording: Recording, out_dir: str | Path, report: rpt.Report | None = None) -> list[Path]:
    """Draw the run's figures as PNG files in ``out_dir`` (created if needed); returns their paths.

    ``report`` is computed from ``recording`` when not given. Raises
    :class:`phalanx.errors.InputError` if the recording has no scenario or no truth.
    """
    if report is None:
        report = rpt.compute_report(recording)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [
        _errors_figure(recording, "tail", out / "errors_tail.png"),
        _errors_figure(recording, "head", out / "errors_head.png"),
        _speeds_figure(recording, out / "speeds.png"),
        _muhat_figure(recording, out / "muhat.png"),
        _shape_error_figure(recording, report, out / "shape_error.png"),
        _trajectories_figure(recording, out / "trajectories.png"),
        _drift_figure(recording, report, out / "centroid_drift.png"),
    ]
