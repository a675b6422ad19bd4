"""A sweep's table (``results.csv``, one row per run) read back, summarised and aggregated over seeds."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phalanx.api import METRICS
from phalanx.errors import InputError

TABLE = "results.csv"
"""The table's file name in a sweep's directory."""

HEAD = ("run", "point", "seed")
TAIL = ("status", "error", *METRICS, "wall_s")

LOWER_IS_WORSE = {"settled", "min_distance_m"}
"""Metrics whose worst value over seeds is the smallest (the others: the largest)."""


def cell_text(value: Any) -> str:
    """A table cell: empty for None, true/false, floats as Python writes them (they read back exact)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(cell_text(v) for v in value) + "]"
    return str(value)


def cell_value(text: str) -> Any:
    """The value of a table cell written by :func:`cell_text`."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    for parse in (int, float):
        try:
            return parse(text)
        except ValueError:
            pass
    return text


@dataclass
class Table:
    """A sweep's rows (dicts of cell values, in run order) and its varied fields (columns)."""

    path: Path
    fields: list[str]
    rows: list[dict[str, Any]]

    def ok(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == "ok"]


def columns(fields: Sequence[str]) -> list[str]:
    return [*HEAD, *fields, *TAIL]


def read_table(path: str | Path) -> Table:
    """The table of a sweep directory (or of its ``results.csv``)."""
    p = Path(path)
    if p.is_dir():
        p = p / TABLE
    if not p.is_file():
        raise InputError(f"{path}: no sweep table ({TABLE}) there; run `phalanx sweep SWEEP.toml --out {path}` first")
    with p.open(newline="") as f:
        reader = csv.DictReader(f)
        header = list(reader.fieldnames or [])
        rows = [{k: cell_value(v or "") for k, v in row.items()} for row in reader]
    if header[: len(HEAD)] != list(HEAD) or header[-len(TAIL) :] != list(TAIL):
        raise InputError(
            f"{p}: not a sweep table (its columns are {', '.join(header)}); give a `phalanx sweep` directory"
        )
    return Table(p, header[len(HEAD) : -len(TAIL)], sorted(rows, key=lambda r: r["run"]))


def metric_value(row: dict[str, Any], metric: str) -> float:
    """A row's metric as a number (True = 1; never settled: infinitely late; missing: NaN)."""
    v = row.get(metric)
    if v is None:
        return math.inf if metric == "settling_time_s" and row.get("status") == "ok" else math.nan
    return float(v)


def worst(values: np.ndarray, metric: str) -> float:
    finite = values[~np.isnan(values)]
    if not len(finite):
        return math.nan
    return float(finite.min() if metric in LOWER_IS_WORSE else finite.max())


def median(values: np.ndarray) -> float:
    finite = values[~np.isnan(values)]
    return float(np.median(finite)) if len(finite) else math.nan


@dataclass
class Grid:
    """A metric over two varied fields: ``x`` and ``y`` values (sorted), ``median`` and ``worst``
    over seeds (and any other varied field) as (len(y), len(x)) arrays, NaN where no run."""

    x_field: str
    y_field: str
    metric: str
    x: list[Any]
    y: list[Any]
    median: np.ndarray
    worst: np.ndarray


def grid(table: Table, x_field: str, y_field: str, metric: str) -> Grid:
    """Aggregate ``metric`` over the runs at each (x, y) cell: median and worst over seeds."""
    for f in (x_field, y_field):
        if f not in table.fields:
            raise InputError(f"{f!r} was not varied in {table.path}; choose among: {', '.join(table.fields)}")
    if metric not in METRICS:
        raise InputError(f"metric {metric!r}: choose one of {', '.join(METRICS)}")
    rows = table.ok()
    xs = sorted({r[x_field] for r in rows}, key=_order)
    ys = sorted({r[y_field] for r in rows}, key=_order)
    med = np.full((len(ys), len(xs)), math.nan)
    bad = np.full((len(ys), len(xs)), math.nan)
    for iy, yv in enumerate(ys):
        for ix, xv in enumerate(xs):
            vals = np.array([metric_value(r, metric) for r in rows if r[x_field] == xv and r[y_field] == yv])
            if len(vals):
                med[iy, ix] = median(vals)
                bad[iy, ix] = worst(vals, metric)
    return Grid(x_field, y_field, metric, xs, ys, med, bad)


def line(table: Table, field: str, metric: str) -> tuple[list[Any], np.ndarray, np.ndarray]:
    """``metric`` against one varied field: its values, median and worst over all other runs."""
    if field not in table.fields:
        raise InputError(f"{field!r} was not varied in {table.path}; choose among: {', '.join(table.fields)}")
    rows = table.ok()
    xs = sorted({r[field] for r in rows}, key=_order)
    med, bad = [], []
    for xv in xs:
        vals = np.array([metric_value(r, metric) for r in rows if r[field] == xv])
        med.append(median(vals))
        bad.append(worst(vals, metric))
    return xs, np.array(med), np.array(bad)


def _order(v: Any) -> tuple[int, Any]:
    return (0, v) if isinstance(v, (int, float)) else (1, str(v))


def summary(table: Table) -> str:
    """The table in a few lines: runs, failures, each varied field's values, each metric's spread."""
    rows, ok = table.rows, table.ok()
    lines = [f"sweep {table.path.parent}: {len(rows)} runs, {len(ok)} ok, {len(rows) - len(ok)} failed"]
    for f in table.fields:
        values = sorted({r[f] for r in rows}, key=_order)
        shown = ", ".join(f"{v:.4g}" if isinstance(v, float) else cell_text(v) for v in values[:8]) + (
            ", ..." if len(values) > 8 else ""
        )
        lines.append(f"  {f}: {len(values)} values ({shown})")
    if ok:
        settled = sum(1 for r in ok if r["settled"])
        lines.append(f"settled: {settled} of {len(ok)} runs ({100 * settled / len(ok):.0f} %)")
        lines.append(f"{'metric':<22} {'min':>10} {'median':>10} {'max':>10}")
        for m in METRICS:
            if m == "settled":
                continue
            vals = np.array([metric_value(r, m) for r in ok])
            finite = vals[np.isfinite(vals)]
            if len(finite):
                lines.append(
                    f"{m:<22} {finite.min():>10.4g} {np.median(finite):>10.4g} {finite.max():>10.4g}"
                    + (f"  ({len(vals) - len(finite)} never)" if len(finite) < len(vals) else "")
                )
    failed = [r for r in rows if r["status"] != "ok"]
    lines += [f"run {r['run']} failed: {r['error']}" for r in failed[:5]]
    if len(failed) > 5:
        lines.append(f"... and {len(failed) - 5} more (the table's error column)")
    return "\n".join(lines)
