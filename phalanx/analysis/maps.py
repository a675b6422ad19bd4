"""Robustness maps of a sweep: a metric over two varied fields (median and worst over seeds),
and a metric against one field. This module only draws (matplotlib's object API on Agg).

The data come from :mod:`phalanx.sweep.table` (``grid`` and ``line``); a map can carry lines
in the fields' own units (a theory's boundary, e.g. the linearised delay margin).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

Line = tuple[Sequence[float], Sequence[float], str]
"""A line on a map: x values, y values (the fields' units) and its legend label."""

LINE_COLORS = ["tab:red", "tab:orange", "white"]
"""The lines' colours on a map, in order (the first line red)."""


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _edges(values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Cell edges around sorted values (midpoints; the outer cells as wide as their neighbour)."""
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def geometric(values: Sequence[Any]) -> bool:
    """True for three or more positive numbers in a constant ratio (a log-spaced range)."""
    if not _numeric(values) or len(values) < 3 or min(values) <= 0:
        return False
    ratios = np.diff(np.log(np.asarray(values, dtype=float)))
    return bool(np.allclose(ratios, ratios[0], rtol=1e-6) and abs(ratios[0]) > 0)


def _axis(values: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, list[str] | None]:
    """(cell centres, cell edges, tick labels or None) of one axis; a log-spaced one gets
    geometric edges (drawn on a log axis)."""
    if geometric(values):
        v = np.asarray(values, dtype=float)
        return v, np.exp(_edges(np.log(v))), None
    if _numeric(values):
        return np.asarray(values, dtype=float), _edges(values), None
    idx = np.arange(len(values), dtype=float)
    return idx, _edges(idx), [str(v) for v in values]


def map_figure(  # noqa: C901 - both panels drawn in one loop, each optional layer (log scale, never-settled marks, threshold contour, lines, axis kinds) a branch
    x: Sequence[Any],
    y: Sequence[Any],
    median: np.ndarray,
    worst: np.ndarray,
    *,
    x_label: str,
    y_label: str,
    metric: str,
    lines: Sequence[Line] = (),
    threshold: float | None = None,
) -> Figure:
    """Two heatmaps side by side: the median and the worst of ``metric`` over seeds, per cell
    ((len(y), len(x)) arrays; NaN cells grey). ``threshold`` draws that level as a contour (e.g.
    the report's 20 mm settling band); ``lines`` are drawn on both panels."""
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    xc, xe, xt = _axis(x)
    yc, ye, yt = _axis(y)
    both = np.concatenate([median[np.isfinite(median)], worst[np.isfinite(worst)]])
    positive = both[both > 0]
    if len(positive) == len(both) and len(both) and positive.max() / positive.min() > 100:
        norm: Normalize = LogNorm(positive.min(), positive.max())
    else:
        norm = Normalize(float(both.min()) if len(both) else 0.0, float(both.max()) if len(both) else 1.0)
    cmap = colormaps["viridis"].with_extremes(bad="0.8", over="0.3")
    axes = fig.subplots(1, 2, sharey=True)
    mesh = None
    for ax, data, title in zip(axes, (median, worst), ("median over seeds", "worst over seeds")):
        shown = np.where(np.isinf(data), np.nan, data)
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap=cmap, norm=norm, shading="flat")
        never = np.isinf(data)
        for iy, ix in zip(*np.nonzero(never)):
            ax.text(xc[ix], yc[iy], "x", ha="center", va="center", color="0.2", fontsize=8)
        if threshold is not None and len(xc) > 1 and len(yc) > 1 and np.isfinite(shown).any():
            finite = np.where(np.isfinite(data), data, np.nanmax(np.where(np.isfinite(data), data, np.nan)) * 10)
            ax.contour(xc, yc, finite, levels=[threshold], colors="white", linewidths=1.5)
        for (lx, ly, label), color in zip(lines, LINE_COLORS * len(lines)):
            ax.plot(lx, ly, color=color, linewidth=2, label=label)
        if geometric(x):
            ax.set_xscale("log")
        if geometric(y):
            ax.set_yscale("log")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_title(f"{metric}: {title}")
        ax.set_xlabel(x_label)
        if xt is not None:
            ax.set_xticks(xc, xt)
        if yt is not None:
            ax.set_yticks(yc, yt)
        if lines:
            ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel(y_label)
    if mesh is not None:
        fig.colorbar(mesh, ax=list(axes), label=metric + ("  (x: never)" if metric == "settling_time_s" else ""))
    return fig


def line_figure(x: Sequence[Any], median: np.ndarray, worst: np.ndarray, *, x_label: str, metric: str) -> Figure:
    """``metric`` against one varied field: the median and the worst over every other run."""
    fig = Figure(figsize=(6.5, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    xc, _, xt = _axis(x)
    ax.plot(xc, np.where(np.isinf(median), np.nan, median), "o-", label="median")
    ax.plot(xc, np.where(np.isinf(worst), np.nan, worst), "s--", label="worst")
    if xt is not None:
        ax.set_xticks(xc, xt)
    if geometric(x):
        ax.set_xscale("log")
    finite = np.concatenate([median[np.isfinite(median)], worst[np.isfinite(worst)]])
    if len(finite) and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    ax.set_xlabel(x_label)
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def save(fig: Figure, path: str | Path, dpi: float = 110.0) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    return p
