"""The simulator's recording process: the same recording as inline, and a finished file when the
simulator is killed or interrupted."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from phalanx.analysis.report import compute_report, report_to_json
from phalanx.recording import read_recording
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DEADLINE_S = 120.0
"""Bound on each wait for a condition (data written, the file finished): each ends as soon as the
condition holds; at load 8-10 on two cores the simulator's start-up alone took most of 30 s."""


@pytest.mark.multiprocess  # the recording process
@pytest.mark.parametrize("sensor", ["ideal", "lidar"])
def test_the_recording_process_writes_what_the_inline_recorder_writes(tmp_path, sensor):
    scn = load_scenario(EXAMPLES / "paper_office_motion.toml", [f"sensor={sensor}"])
    run_lockstep(scn, 20.0, tmp_path / "inline.mcap")
    beside = run_lockstep(scn, 20.0, tmp_path / "beside.mcap", recorder_process=True)
    a, b = read_recording(tmp_path / "inline.mcap"), read_recording(tmp_path / "beside.mcap")
    assert a.complete and b.complete
    assert a.message_counts == b.message_counts
    np.testing.assert_array_equal(a.truth.positions, b.truth.positions)
    for robot in a.telemetry:
        np.testing.assert_array_equal(a.telemetry[robot].muhat, b.telemetry[robot].muhat)
    assert beside.recorded is not None
    # the same run's report from what the recording process kept, and from its file (the
    # reports of two runs differ in their measured compute times only)
    assert report_to_json(compute_report(beside.recorded)) == report_to_json(compute_report(b))


@contextlib.contextmanager
def _running_sim(tmp_path: Path, out: Path) -> Iterator[subprocess.Popen]:
    """``phalanx sim`` writing ``out`` in a process group of its own, once it has written data;
    the group (the recording process too) is killed at the end."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "phalanx", "sim", "--sensor", "ideal", "--duration", "100000", "--no-figures"]
        + ["--no-progress", "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the test can end the recording process too
    )
    try:
        _wait_for_data(out, proc)
        yield proc
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=DEADLINE_S)


def _wait_for_data(out: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and out.stat().st_size > 200_000:  # several flushed chunks
            return
        time.sleep(0.1)
    raise AssertionError(f"the simulator wrote no data in {DEADLINE_S:g} s (exit status {proc.poll()})")


def _finished(out: Path):
    """The recording once its writer has finished it (summary written), within the deadline."""
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        rec = read_recording(out)
        if rec.complete:
            return rec
        time.sleep(0.2)
    raise AssertionError(f"{out} was not finished within {DEADLINE_S:g} s")


@pytest.mark.multiprocess
def test_killing_the_simulator_leaves_a_finished_recording(tmp_path):
    out = tmp_path / "run.mcap"
    with _running_sim(tmp_path, out) as proc:
        os.kill(proc.pid, signal.SIGKILL)  # the simulator only: the recording process lives on
        proc.wait(timeout=DEADLINE_S)
        rec = _finished(out)
        assert not rec.truncated
        assert rec.duration_s > 10.0
        assert len(rec.truth) > 100 and set(rec.telemetry) == {1, 2, 3, 4}


@pytest.mark.multiprocess
def test_ctrl_c_ends_the_run_with_a_finished_recording(tmp_path):
    out = tmp_path / "run.mcap"
    with _running_sim(tmp_path, out) as proc:
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: the whole process group
        _, err = proc.communicate(timeout=DEADLINE_S)
        assert b"Traceback" not in err, err.decode()
        rec = _finished(out)
        assert not rec.truncated and rec.duration_s > 10.0
