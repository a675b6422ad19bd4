"""Running sweeps: a real process pool, restarts that skip finished runs, failures kept as rows,
recordings only when asked, and the command line. The tests on a pool of worker processes carry
the multiprocess marker; the rest run on a thread pool (any executor will do)."""

from __future__ import annotations

import csv
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phalanx import api
from phalanx.cli import app
from phalanx.errors import InputError
from phalanx.sweep.runner import executor_for, run_sweep
from phalanx.sweep.spec import parse_sweep
from phalanx.sweep.table import read_table

SWEEP = """
scenario = "paper_static_calibrated"
duration_s = 3
seeds = 2
{extra}
[set]
sensor = "ideal"
[[vary]]
field = "gains.kappa"
values = [0.5, 2.0]
[[vary]]
field = "network.scan.delay_s"
values = [0.0, 0.3]
"""


def rows_without_wall_time(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_table(path).rows]


@pytest.fixture(scope="module")
def pooled(tmp_path_factory):
    """The sweep on a real pool of two spawned processes."""
    out = tmp_path_factory.mktemp("pool")
    sweep = parse_sweep(SWEEP.format(extra=""))
    with executor_for(jobs=2) as pool:
        result = run_sweep(sweep, out, pool)
    return sweep, out, result


@pytest.mark.multiprocess  # a pool of spawned worker processes
def test_every_run_is_a_row_equal_to_the_api_run_with_its_seed_and_values(pooled):
    sweep, out, result = pooled
    assert (result.total, result.ran, result.failed) == (8, 8, 0)
    table = read_table(out)
    assert table.fields == ["gains.kappa", "network.scan.delay_s"]
    assert [r["run"] for r in table.rows] == list(range(8))
    for row in (table.rows[0], table.rows[7]):
        run = sweep.runs[row["run"]]
        alone = api.run("paper_static_calibrated", overrides=sweep.overrides(run), seed=run.seed, duration=3)
        assert {k: row[k] for k in alone.row()} == alone.row()
        assert row["seed"] == run.seed and row["gains.kappa"] == run.values["gains.kappa"]


@pytest.mark.multiprocess  # a pool of spawned worker processes
def test_a_restarted_sweep_skips_what_it_finished(pooled, tmp_path):
    sweep, out, _ = pooled
    before = (out / "results.csv").read_text()
    with ThreadPoolExecutor(1) as pool:
        again = run_sweep(sweep, out, pool)
    assert (again.skipped, again.ran) == (8, 0)
    assert (out / "results.csv").read_text() == before
    # a sweep killed half way: the table has the first rows only; the rest is run, the same as in one go
    half = tmp_path / "half"
    half.mkdir()
    (half / "sweep.toml").write_text(sweep.text)
    lines = before.splitlines(keepends=True)
    (half / "results.csv").write_text("".join(lines[:4]))
    with ThreadPoolExecutor(2) as pool:
        resumed = run_sweep(sweep, half, pool)
    assert (resumed.skipped, resumed.ran) == (3, 5)
    assert rows_without_wall_time(half) == rows_without_wall_time(out)


@pytest.mark.multiprocess  # a pool of spawned worker processes
def test_a_directory_of_another_sweep_is_refused_unless_forced(pooled, tmp_path):
    sweep, out, _ = pooled
    other = parse_sweep(SWEEP.format(extra="seed = 5"))
    with ThreadPoolExecutor(1) as pool:
        with pytest.raises(InputError, match="another sweep"):
            run_sweep(other, out, pool)


def test_a_failing_run_is_a_row_with_its_error_and_the_sweep_goes_on(tmp_path):
    # side 2.5 m at scale 1.9 stretches the diagonal beyond the LIDAR's 6 m: only that combination fails
    text = """
scenario = "paper_static_calibrated"
duration_s = 2
[set]
sensor = "ideal"
[[vary]]
field = "formation.side_m"
values = [1.0, 2.5]
[[vary]]
field = "limits.max_scale"
values = [1.2, 1.9]
"""
    with ThreadPoolExecutor(2) as pool:
        result = run_sweep(parse_sweep(text), tmp_path, pool)
    rows = read_table(tmp_path).rows
    assert result.failed == 1 and len(rows) == 4
    (bad,) = [r for r in rows if r["status"] == "error"]
    assert (bad["formation.side_m"], bad["limits.max_scale"]) == (2.5, 1.9)
    assert "limits.max_scale" in bad["error"] and bad["final_shape_error_m"] is None
    assert all(r["final_shape_error_m"] is not None for r in rows if r is not bad)
    with ThreadPoolExecutor(1) as pool:
        retried = run_sweep(parse_sweep(text), tmp_path, pool, retry_errors=True)
    assert (retried.skipped, retried.ran, retried.failed) == (3, 1, 1)


def test_recordings_are_kept_only_when_asked(tmp_path):
    with ThreadPoolExecutor(2) as pool:
        run_sweep(parse_sweep(SWEEP.format(extra="record = true")), tmp_path / "kept", pool)
        run_sweep(parse_sweep(SWEEP.format(extra="")), tmp_path / "none", pool)
    assert sorted(p.name for p in (tmp_path / "kept" / "runs").iterdir()) == [f"run-{k:04d}.mcap" for k in range(8)]
    assert not list((tmp_path / "none").rglob("*.mcap"))


@pytest.mark.multiprocess  # a pool of spawned worker processes
def test_the_command_line_runs_a_sweep_and_reports_it(tmp_path):
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text(SWEEP.format(extra=""))
    out = tmp_path / "out"
    runner = CliRunner()
    result = runner.invoke(app, ["sweep", str(sweep_file), "--out", str(out), "--jobs", "2", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "8 runs, 0 finished before, 8 run now (0 failed)" in result.output
    with (out / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 8
    report = runner.invoke(app, ["report", str(out)])
    assert report.exit_code == 0, report.output
    assert "8 runs, 8 ok, 0 failed" in report.output and "gains.kappa: 2 values (0.5, 2)" in report.output
    names = sorted(p.name for p in (out / "figures").iterdir())
    assert names == [
        "line_gains.kappa_final_shape_error_m.png",
        "line_network.scan.delay_s_final_shape_error_m.png",
        "map_final_shape_error_m.png",
    ]
    bad = runner.invoke(app, ["sweep", str(tmp_path / "missing.toml")])
    assert bad.exit_code == 2 and "no such sweep file" in bad.output
    bad_metric = runner.invoke(app, ["report", str(out), "--metric", "speed"])
    assert bad_metric.exit_code == 2 and "metric 'speed'" in bad_metric.output


def blas_threads() -> dict[str, str | None]:
    import os

    return {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


@pytest.mark.multiprocess  # a pool of spawned worker processes
def test_pool_workers_run_one_blas_thread_each_unless_told_otherwise(monkeypatch):
    """The local pool's workers start as Dask's nanny starts its own: one BLAS thread each (the
    pool fills the cores; BLAS threads on top slowed a 64-robot rigidity check 100-fold), a value
    the caller set is kept, and this process's environment is as it was afterwards."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    before = blas_threads()
    with executor_for(jobs=1) as pool:
        seen = pool.submit(blas_threads).result(timeout=120)
    assert seen == {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": "1"}
    assert blas_threads() == before == {"OMP_NUM_THREADS": None, "MKL_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": None}
