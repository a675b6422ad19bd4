"""A sweep on a real Dask cluster (a `dask scheduler` and two `dask worker` processes on
127.0.0.1) gives the same table as on the local process pool, row for row."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

from phalanx.errors import InputError
from phalanx.sweep.runner import executor_for, run_sweep
from phalanx.sweep.spec import parse_sweep
from phalanx.sweep.table import read_table
from tests.runtime.helpers import Process, free_port, wait_until

pytestmark = pytest.mark.multiprocess

SWEEP = """
scenario = "paper_static_calibrated"
duration_s = 3
seeds = 2
[set]
sensor = "ideal"
[[vary]]
field = "network.scan.delay_s"
values = [0.0, 0.3]
[[vary]]
field = "network.command.loss"
values = [0.0, 0.2]
"""


def _dask(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("dask")), *args]


def stop_group(proc: Process) -> None:
    """SIGINT, then the whole process group (a worker's nanny and its worker) is gone."""
    proc.stop(signal.SIGINT)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.fixture
def cluster(tmp_path):
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = Process(
        _dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"), tmp_path / "scheduler.log"
    )
    workers = []
    try:
        assert scheduler.wait_for_log("Scheduler at", 60), scheduler.log_text()
        for k in range(2):
            workers.append(
                Process(
                    _dask(
                        "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-dashboard", "--name", f"w{k}"
                    ),
                    tmp_path / f"worker{k}.log",
                )
            )
        assert wait_until(lambda: scheduler.log_text().count("Register worker") >= 2, 90), scheduler.log_text()
        yield address
    finally:
        for proc in [*workers, scheduler]:
            stop_group(proc)


def without_wall_time(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_table(out).rows]


def test_the_clusters_table_equals_the_local_one_row_for_row(cluster, tmp_path):
    sweep = parse_sweep(SWEEP)
    with executor_for(scheduler=cluster) as executor:
        on_cluster = run_sweep(sweep, tmp_path / "cluster", executor)
    with executor_for(jobs=2) as pool:
        local = run_sweep(sweep, tmp_path / "local", pool)
    assert on_cluster.ran == local.ran == 8 and on_cluster.failed == local.failed == 0
    assert without_wall_time(tmp_path / "cluster") == without_wall_time(tmp_path / "local")


def test_an_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(InputError, match="cannot reach a Dask scheduler"):
        with executor_for(scheduler=f"tcp://127.0.0.1:{free_port()}"):
            pass
