"""``phalanx sweep``: a sweep file's runs on the local cores or a Dask cluster, one table row each."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import fail
from phalanx.errors import InputError

log = logging.getLogger("phalanx")


def sweep(
    sweep_file: Annotated[
        Optional[str],
        typer.Argument(metavar="SWEEP", help="A sweep file (TOML), or the name of one shipped in the package."),
    ] = None,
    out: Annotated[
        Optional[Path],
        typer.Option(help="The sweep's directory: its table, sweep file and recordings (default: runs/<sweep>/)."),
    ] = None,
    jobs: Annotated[
        Optional[int], typer.Option(help="Local processes running runs side by side (default: one per core).")
    ] = None,
    scheduler: Annotated[
        Optional[str],
        typer.Option(
            help="Run on this Dask cluster instead (tcp://HOST:PORT of its `dask scheduler`; needs the dask extra of phalanx)."
        ),
    ] = None,
    force: Annotated[bool, typer.Option(help="Start over: drop the table a previous sweep left in --out.")] = False,
    retry_errors: Annotated[bool, typer.Option(help="Run the runs that failed last time again.")] = False,
    list_: Annotated[
        bool, typer.Option("--list", help="List the sweep files shipped in the package and exit.")
    ] = False,
    progress: Annotated[
        bool, typer.Option(help="Show a progress bar with runs done and time left (on a terminal).")
    ] = True,
) -> None:
    """Run a parameter sweep: every run of a sweep file, one row each in <out>/results.csv.

    A re-started sweep skips the runs it finished; a run that fails is recorded with its error.
    `phalanx report <out>` prints the summary and draws the maps.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn  # start-up: only here

    from phalanx.sweep.runner import executor_for, run_sweep  # start-up: only the sweep verbs
    from phalanx.sweep.spec import load_sweep, sweep_names  # start-up: only the sweep verbs

    if list_:
        for name in sweep_names():
            typer.echo(name)
        return
    if sweep_file is None:
        fail("give a sweep file (or the name of a packaged one: phalanx sweep --list)")
        return
    try:
        spec = load_sweep(sweep_file)
        directory = out if out is not None else Path("runs") / Path(spec.source).stem
        log.info("sweep %s: %d runs of %s into %s", spec.source, len(spec.runs), spec.scenario_source, directory)
        with executor_for(jobs, scheduler) as executor:
            if progress and sys.stderr.isatty():
                columns = (
                    *Progress.get_default_columns()[:1],
                    BarColumn(),
                    MofNCompleteColumn(),
                    TimeRemainingColumn(),
                )
                with Progress(*columns, transient=True) as bar:
                    task = bar.add_task("runs", total=len(spec.runs))
                    result = run_sweep(
                        spec,
                        directory,
                        executor,
                        force=force,
                        retry_errors=retry_errors,
                        progress=lambda done, total: bar.update(task, completed=done),
                    )
            else:
                result = run_sweep(spec, directory, executor, force=force, retry_errors=retry_errors)
    except InputError as exc:
        fail(str(exc))
    typer.echo(
        f"sweep {directory}: {result.total} runs, {result.skipped} finished before, {result.ran} run now "
        f"({result.failed} failed) in {result.wall_s:.1f} s; table {result.table}"
    )
