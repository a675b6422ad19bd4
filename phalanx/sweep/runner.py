"""Running a sweep: :func:`phalanx.api.run` mapped over its runs on any executor, one row each.

The executor is any ``concurrent.futures.Executor``: a local process pool (``--jobs N``), or a
Dask cluster's (``distributed.Client(address).get_executor()``, ``--scheduler``); Phalanx
schedules nothing itself. A task carries the scenario's text, not its path, so a worker on
another host needs only Phalanx installed.

The sweep's directory holds ``sweep.toml`` (the sweep file it runs), ``results.csv`` (a row is
appended as each run ends, so a killed sweep keeps what it finished; at the end the table is
rewritten in run order) and, when asked, ``runs/run-NNNN.mcap``. Started again on the same
directory, a sweep skips the runs it finished. A run that fails is a row with its error.
"""

from __future__ import annotations

import csv
import logging
import multiprocessing
import os
import time
import tomllib
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from phalanx import api
from phalanx.errors import InputError
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.validate import decode_checked
from phalanx.sweep.spec import Run, Sweep, SweepFile
from phalanx.sweep.table import TABLE, cell_text, columns, read_table

log = logging.getLogger("phalanx.sweep")

SWEEP_FILE = "sweep.toml"


class RunTask(msgspec.Struct, frozen=True, kw_only=True):
    """All a worker needs for one run (picklable, no paths of the submitting host but the
    recording's, when one is kept)."""

    run: int
    seed: int
    scenario_text: str
    scenario_source: str
    overrides: dict[str, Any]
    duration_s: float | None
    record: str | None


def execute(task: RunTask) -> dict[str, Any]:
    """One run in a worker: the metrics row, or the error (one line) if the run failed."""
    start = time.perf_counter()
    try:
        sets = api.overrides_to_sets({**task.overrides, "seed": task.seed})
        scn = resolve(parse_scenario_file(task.scenario_text, task.scenario_source, sets), task.scenario_source)
        m = api.run(scn, duration=task.duration_s, record=task.record if task.record is not None else False)
        return {"status": "ok", "error": "", **m.row(), "wall_s": m.wall_s}
    except Exception as exc:  # noqa: BLE001 - a failed run is a row of the table, and the sweep goes on
        return {"status": "error", "error": one_line(exc), "wall_s": time.perf_counter() - start}


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@dataclass
class SweepResult:
    """How a sweep went: runs in it, skipped (finished before), run now, failed now, the table."""

    total: int
    skipped: int
    ran: int
    failed: int
    table: Path
    wall_s: float


def prepare(sweep: Sweep, out: Path, *, force: bool = False, retry_errors: bool = False) -> dict[int, dict[str, Any]]:
    """Make ``out`` the sweep's directory; the rows of the runs it finished already (kept).

    A directory that holds another sweep's results is refused unless ``force`` (which starts
    over). ``retry_errors`` runs the failed runs again.
    """
    out.mkdir(parents=True, exist_ok=True)
    saved = out / SWEEP_FILE
    table = out / TABLE
    if force:
        table.unlink(missing_ok=True)
    elif saved.exists() and saved.read_text() != sweep.text:
        raise InputError(
            f"{out} holds the results of another sweep ({saved} differs from {sweep.source}); "
            "pass another --out, or --force to start over"
        )
    saved.write_text(sweep.text)
    if not table.exists():
        return {}
    done = read_table(table)
    if done.fields != sweep.fields:
        raise InputError(f"{table} has columns for {done.fields}, not {sweep.fields}; pass another --out or --force")
    return {r["run"]: r for r in done.rows if not (retry_errors and r["status"] != "ok")}


def saved_metric(out: str | Path) -> str:
    """The metric the sweep file kept in directory ``out`` maps (its ``metric``)."""
    saved = Path(out) / SWEEP_FILE
    if saved.exists():
        try:
            data = tomllib.loads(saved.read_text())
            return decode_checked(data, SweepFile, str(saved)).metric
        except (tomllib.TOMLDecodeError, InputError):
            pass
    return SweepFile(scenario="").metric


def task_of(sweep: Sweep, run: Run, out: Path) -> RunTask:
    return RunTask(
        run=run.run,
        seed=run.seed,
        scenario_text=sweep.scenario_text,
        scenario_source=sweep.scenario_source,
        overrides=sweep.overrides(run),
        duration_s=sweep.duration_s,
        record=str((out / "runs" / f"run-{run.run:04d}.mcap").resolve()) if sweep.record else None,
    )


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    executor: Executor,
    *,
    force: bool = False,
    retry_errors: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run every run of ``sweep`` not finished in ``out`` on ``executor``; the table in ``out``.

    ``progress(done, total)`` is called as runs end (``done`` counts the skipped ones too).
    """
    start = time.perf_counter()
    out = Path(out)
    finished = prepare(sweep, out, force=force, retry_errors=retry_errors)
    header = columns(sweep.fields)
    todo = [r for r in sweep.runs if r.run not in finished]
    if sweep.record:
        (out / "runs").mkdir(exist_ok=True)
    rows = dict(finished)
    failed = 0
    table = out / TABLE
    _write(table, header, [rows[k] for k in sorted(rows)])  # what is kept, without the rows to retry
    if progress is not None:
        progress(len(finished), len(sweep.runs))
    with table.open("a", newline="") as f:
        writer = csv.writer(f)
        futures: dict[Future[dict[str, Any]], Run] = {executor.submit(execute, task_of(sweep, r, out)): r for r in todo}
        try:
            for future in as_completed(futures):
                run = futures[future]
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 - the worker died (a lost process, a cluster error)
                    outcome = {"status": "error", "error": one_line(exc)}
                row = {"run": run.run, "point": run.point, "seed": run.seed, **run.values, **outcome}
                failed += row["status"] != "ok"
                rows[run.run] = row
                writer.writerow([cell_text(row.get(c)) for c in header])
                f.flush()
                if progress is not None:
                    progress(len(rows), len(sweep.runs))
        finally:
            for future in futures:
                future.cancel()
    _write(table, header, [rows[k] for k in sorted(rows)])
    log.info("sweep %s: %d runs, %d skipped, %d run, %d failed", out, len(sweep.runs), len(finished), len(todo), failed)
    return SweepResult(len(sweep.runs), len(finished), len(todo), failed, table, time.perf_counter() - start)


def _write(path: Path, header: list[str], rows: list[dict[str, Any]]) -> None:
    """The table in run order, atomically."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow([cell_text(row.get(c)) for c in header])
    os.replace(tmp, path)


WORKER_ENVIRON = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
"""What a local pool's workers start with (unless already set): one BLAS thread each, as Dask's
nanny starts its workers (``distributed.nanny.pre-spawn-environ``). A run is single-threaded and
the pool already fills the cores; with BLAS's own threads on top, a 169 x 128 SVD (a 64-robot
lattice's rigidity check) took 80 to 450 ms on a busy 2-core machine instead of 1 ms."""


@contextmanager
def worker_environ() -> Iterator[None]:
    """:data:`WORKER_ENVIRON` in ``os.environ`` while the pool spawns its workers (they inherit it;
    this process's own libraries are loaded already), the caller's values kept, and put back after."""
    added = {k: v for k, v in WORKER_ENVIRON.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextmanager
def executor_for(jobs: int | None = None, scheduler: str | None = None) -> Iterator[Executor]:
    """The executor a sweep runs on: a pool of ``jobs`` local processes (default: one per core),
    or, with ``scheduler`` (``tcp://HOST:PORT``), the executor of that Dask cluster."""
    if scheduler is None:
        if jobs is not None and jobs < 1:
            raise InputError(f"--jobs {jobs}: give at least 1 process")
        # spawn: workers start clean, whatever threads the parent runs (its progress bar); they
        # are spawned as runs are submitted, so the environment holds while the pool is in use
        with (
            worker_environ(),
            ProcessPoolExecutor(
                max_workers=jobs or os.cpu_count() or 1, mp_context=multiprocessing.get_context("spawn")
            ) as pool,
        ):
            yield pool
        return
    try:
        from distributed import Client  # the optional extra: phalanx[dask]
    except ImportError:
        raise InputError(
            f"--scheduler {scheduler}: Dask's distributed package is not installed; pip install 'phalanx[dask]'"
        ) from None
    try:
        client = Client(scheduler, timeout=10, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc}); is `dask scheduler` running?"
        ) from None
    try:
        log.info("sweep on the Dask cluster %s: %d workers", scheduler, len(client.scheduler_info()["workers"]))
        yield client.get_executor(pure=False)
    finally:
        client.close()
