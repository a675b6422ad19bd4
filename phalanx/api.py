"""Phalanx from Python: run a scenario and get the report's metrics, without the command line.

::

    from phalanx import api

    m = api.run("paper_static_calibrated", overrides={"sensor": "ideal", "gains.kappa": 2.0}, seed=3, duration=60)
    m.settled, m.settling_time_s, m.final_shape_error_m   # bool, [s], [m]
    m.report                                              # the whole phalanx.analysis.report.Report
    api.run("paper_static_calibrated", record="run.mcap").recording   # keep the MCAP recording too

:func:`run` is what ``phalanx sweep`` maps over its runs (a local process pool or a Dask
cluster's executor); :class:`RunMetrics` is one row of a sweep's table.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from phalanx.analysis.report import Report, compute_report
from phalanx.errors import InputError
from phalanx.recording import Recording
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario
from phalanx.scenario.validate import toml_literal
from phalanx.sim.lockstep import run_lockstep

METRICS = (
    "settled",
    "settling_time_s",
    "final_shape_error_m",
    "rms_shape_error_m",
    "wander_m",
    "mu_error_max_m",
    "min_distance_m",
    "max_speed_m_s",
    "lost_fraction_max",
)
"""The metrics of a run, in a sweep table's column order (see :class:`RunMetrics`)."""


class RunMetrics(msgspec.Struct, frozen=True, kw_only=True):
    """What one run did, from its recording (the report's definitions, docs/REPRODUCTION.md).

    ``settled``: every true distance came within the report's band (20 mm up to four robots,
    :func:`phalanx.analysis.health.shape_band_m`) of the commanded shape and stayed there to the end; ``settling_time_s`` [s] when (None if never);
    ``final_shape_error_m`` the largest edge error at the end, ``rms_shape_error_m`` the RMS
    over edges in the last 5 s [m]; ``wander_m`` how far the centroid moved after settling,
    net of commanded motion (the report's centroid drift; None if never settled);
    ``mu_error_max_m`` the worst |mu-hat - mu| over the estimated edges [m] (None without
    estimators); ``min_distance_m`` the smallest distance between two robots over the run [m];
    ``max_speed_m_s`` the largest speed of any robot [m/s]; ``lost_fraction_max`` the largest
    share of (tick, neighbour) pairs a robot had its neighbour untracked. ``ticks`` control
    ticks of all robots, ``wall_s`` [s] how long the run took on this host. ``report`` is the
    whole :class:`~phalanx.analysis.report.Report`, ``recording`` the MCAP file if one was kept.
    """

    settled: bool
    settling_time_s: float | None
    final_shape_error_m: float
    rms_shape_error_m: float
    wander_m: float | None
    mu_error_max_m: float | None
    min_distance_m: float
    max_speed_m_s: float
    lost_fraction_max: float | None
    duration_s: float
    ticks: int
    wall_s: float
    report: Report
    recording: Path | None = None

    def row(self) -> dict[str, Any]:
        """The metrics (:data:`METRICS`) as plain values, for a table."""
        return {name: getattr(self, name) for name in METRICS}


def overrides_to_sets(overrides: Mapping[str, Any] | None) -> list[str]:
    """``{"gains.kappa": 2.0, "sensor": "ideal"}`` -> ``["gains.kappa=2.0", 'sensor="ideal"']``
    (the ``--set`` assignments of the command line)."""
    return [f"{key}={toml_literal(value)}" for key, value in (overrides or {}).items()]


def load(
    scenario: str | Path | None = None, overrides: Mapping[str, Any] | None = None, seed: int | None = None
) -> Scenario:
    """Resolve ``scenario`` (a file, an example's name, None for the default) with ``overrides``
    (dotted field -> value, as ``--set`` takes them) and ``seed``."""
    sets = overrides_to_sets(overrides)
    if seed is not None:
        sets.append(f"seed={int(seed)}")
    return load_scenario(scenario, sets)


def metrics_of(recording: Recording, duration_s: float, ticks: int, wall_s: float) -> RunMetrics:
    """The :class:`RunMetrics` of a recorded run."""
    rep = compute_report(recording)
    truth = recording.truth
    positions = truth.positions
    n = positions.shape[1]
    closest = math.inf
    if n >= 2 and len(truth):
        i, j = np.triu_indices(n, 1)
        closest = float(np.linalg.norm(positions[:, i] - positions[:, j], axis=2).min())
    mu = [abs(e.mu_error_m) for e in rep.edges if e.mu_error_m is not None]
    lost = [r.lost_fraction for r in rep.per_robot if r.lost_fraction is not None]
    return RunMetrics(
        settled=rep.settling_time_s is not None,
        settling_time_s=rep.settling_time_s,
        final_shape_error_m=rep.final_shape_error_m,
        rms_shape_error_m=rep.rms_shape_error_m,
        wander_m=rep.centroid_drift_m,
        mu_error_max_m=max(mu) if mu else None,
        min_distance_m=closest,
        max_speed_m_s=float(truth.speeds.max()) if len(truth) else 0.0,
        lost_fraction_max=max(lost) if lost else None,
        duration_s=duration_s,
        ticks=ticks,
        wall_s=wall_s,
        report=rep,
    )


def run(
    scenario: str | Path | Scenario | None = None,
    overrides: Mapping[str, Any] | None = None,
    seed: int | None = None,
    duration: float | None = None,
    record: bool | str | Path = False,
) -> RunMetrics:
    """Run ``scenario`` lock-stepped on simulated time and return its :class:`RunMetrics`.

    ``scenario``: a scenario file, a packaged example's name, a resolved
    :class:`~phalanx.scenario.Scenario`, or None (the default example). ``overrides``: dotted
    field -> value, any field ``--set`` takes (``{"network.scan.delay_s": 0.2}``); ``seed``
    replaces the scenario's; ``duration`` [simulated s] its ``duration_s``. ``record``: False
    keeps no file (the report is computed in memory), a path writes the MCAP recording there,
    True to ``runs/<scenario>/run.mcap``. Raises :class:`~phalanx.errors.InputError` (its
    message names the field and the fix) on a bad scenario, override or duration.
    """
    if isinstance(scenario, Scenario):
        if overrides or seed is not None:
            raise InputError(
                "overrides and seed apply to a scenario file or example name, not to a resolved Scenario; "
                "pass the file (or its name) instead"
            )
        scn = scenario
    else:
        scn = load(scenario, overrides, seed)
    total = float(scn.duration_s if duration is None else duration)
    if not (math.isfinite(total) and total > 0):
        raise InputError(f"duration {duration!r} must be a positive number of simulated seconds")
    out: Path | None = None
    if record is True:
        out = Path("runs") / (Path(scn.source).stem if scn.source else "run") / "run.mcap"
    elif record is not False:
        out = Path(record)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    result = run_lockstep(scn, total, out, in_memory=out is None)
    if result.recorded is None:  # never: a recorder was always given
        raise InputError("the run recorded nothing; report it as a bug")
    wall = time.perf_counter() - start
    metrics = metrics_of(result.recorded, total, sum(result.ticks.values()), wall)
    return msgspec.structs.replace(metrics, recording=out)
