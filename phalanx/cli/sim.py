"""``phalanx sim``: a scenario lock-stepped on simulated time in one process, recorded, then reported."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import (
    NON_NEGATIVE,
    POSITIVE,
    AgentsOpt,
    JsonOpt,
    ScenarioArg,
    SetOpt,
    fail,
    load,
    path_not_option,
)
from phalanx.cli.report import report_and_figures
from phalanx.errors import InputError
from phalanx.scenario.schema import Scenario

log = logging.getLogger("phalanx")


def sim(
    scenario: ScenarioArg = None,
    duration: Annotated[
        Optional[float], typer.Option(help="Simulated seconds to run (default: the scenario's duration_s)."), POSITIVE
    ] = None,
    seed: Annotated[
        Optional[int],
        typer.Option(help="Random seed; the same seed gives the same recording (default: the scenario's)."),
        NON_NEGATIVE,
    ] = None,
    out: Annotated[
        Optional[Path],
        typer.Option(
            help="MCAP recording to write (default: runs/<scenario>/run.mcap, replaced on every run); "
            "an existing one is kept unless --force.",
            callback=path_not_option,
        ),
    ] = None,
    force: Annotated[bool, typer.Option(help="Replace --out if it exists.")] = False,
    sensor: Annotated[
        Optional[str],
        typer.Option(
            help="lidar (ray-cast scans, perception) or ideal (neighbours' range and bearing handed over, fast)."
        ),
    ] = None,
    figures: Annotated[bool, typer.Option(help="Also write the report's figures next to the recording.")] = True,
    scans: Annotated[bool, typer.Option(help="Record every LIDAR scan too (large files).")] = False,
    set_: SetOpt = None,
    agents: AgentsOpt = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar (on a terminal).")] = True,
    json_: JsonOpt = False,
) -> None:
    """Run a scenario lock-stepped on simulated time in one process, record it, and report."""
    from rich.progress import Progress  # start-up: only the simulator's progress bar

    from phalanx.sim.lockstep import run_lockstep  # start-up: agent processes never load the simulator

    extra = {}
    if seed is not None:
        extra["seed"] = str(seed)
    if sensor is not None:
        if sensor not in ("lidar", "ideal"):
            fail(f"--sensor {sensor!r}: choose lidar or ideal")
        extra["sensor"] = f'"{sensor}"'
    try:
        scn = _scenario(scenario, set_, extra, agents)
    except InputError as exc:
        fail(str(exc), as_json=json_)
    stem = Path(scn.source).stem if scn.source else "run"
    out_path = out if out is not None else Path("runs") / stem / "run.mcap"
    if out is not None and out.is_dir():
        fail(f"--out {out} is a directory; give the recording's file name (e.g. {out / 'run.mcap'})")
    if out is not None and out.exists() and not force:
        fail(f"--out {out} exists; give a new path, or --force to replace it")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    total = float(duration if duration is not None else scn.duration_s)
    if total <= 0:
        fail(f"--duration {total!r} must be greater than zero")
    log.info(
        "sim scenario=%s fleet=%s robots=%d sensor=%s seed=%d duration=%gs",
        scn.source,
        scn.fleet,
        scn.n,
        scn.sensor,
        scn.seed,
        total,
    )
    if scn.port.kind != "world":
        log.info("sim runs every agent on the world's port (port.kind=%s is for phalanx up and agents)", scn.port.kind)
    beside = (os.cpu_count() or 1) > 1  # the recording in its own process, beside the loops
    if progress and sys.stderr.isatty():
        with Progress(transient=True) as bar:
            task = bar.add_task("simulating", total=total)
            result = run_lockstep(
                scn,
                total,
                out_path,
                include_scans=scans,
                progress=lambda t, d: bar.update(task, completed=t),
                recorder_process=beside,
            )
    else:
        result = run_lockstep(scn, total, out_path, include_scans=scans, recorder_process=beside)
    log.info(
        "sim recorded %s ticks=%d scans=%d dropped=%d",
        out_path,
        sum(result.ticks.values()),
        result.scans,
        result.dropped,
    )
    report_and_figures(
        out_path,
        out_path.parent / "figures" if figures else None,
        as_json=json_,
        write_json=out_path.with_suffix(".report.json"),
        recorded=result.recorded,
    )


def _scenario(
    scenario: Path | None, overrides: list[str] | None, extra: dict[str, str], agents: int | None
) -> Scenario:
    """The run's scenario; with ``agents``, the fleet ``phalanx up --agents N`` would start."""
    scn = load(scenario, overrides, **extra)
    if agents is None or agents == scn.n:
        return scn
    from phalanx.runtime.launcher import resolve_fleet  # start-up: only --agents loads up's fleet-size rule

    sets = list(overrides or []) + [f"{k}={v}" for k, v in extra.items()]
    return resolve_fleet(scenario, sets, agents)[1]
