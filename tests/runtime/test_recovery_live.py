"""Recovery in ``phalanx up``: limits overridden, a translation the LIDAR cannot follow (0.4 m/s
for up to 3 s, then an abrupt stop) breaks the square's tracks; ``phalanx operator stop`` and perception re-acquires its neighbours from
their last estimates and the a-priori guess: the shape is back within 2 cm within 30 s.

Judged from the recording (ground truth), one bounded run: it is stopped once the recording
(read while it is written) shows the shape back for the last three seconds, at most 30 s after
the stop.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from phalanx.analysis.report import shape_errors
from phalanx.recording import read_recording
from tests.runtime.helpers import Process, up_argv, wait_for_recording

pytestmark = pytest.mark.multiprocess

START_BOUND_S = 60.0
RECOVER_S = 30.0
FAST_S = 3.0
"""The longest the fast translation runs before the stop (shorter once the square is seen broken)."""
BACK_SAMPLES = 60
"""Truth samples (20 Hz: the last three seconds) within the band that end the run early."""


def back_since(rec, t_stop: float) -> bool:
    """The last BACK_SAMPLES truth samples all after wall time ``t_stop`` and within 2 cm."""
    if len(rec.truth.t) < BACK_SAMPLES or rec.truth.log_time_ns[-BACK_SAMPLES] / 1e9 <= t_stop:
        return False
    return bool(np.abs(shape_errors(rec)[-BACK_SAMPLES:]).max() < 0.02)


def broken_since(rec, t_fast: float) -> bool:
    """A robot has lost a track and the shape is 5 cm off since wall time ``t_fast``."""
    after = rec.truth.log_time_ns / 1e9 >= t_fast
    if not after.any() or not np.abs(shape_errors(rec)[after]).max() > 0.05:
        return False
    return any((~tel.tracked[tel.log_time_ns / 1e9 >= t_fast]).any() for tel in rec.telemetry.values())


def test_stop_brings_the_square_back_after_its_tracks_are_lost(tmp_path):
    run_dir, record = tmp_path / "run", tmp_path / "run.mcap"
    up = Process(
        up_argv(run_dir, record, "--duration", "300", "--set", "limits.max_speed_m_s=1"),
        tmp_path / "up.log",
    )
    env = dict(os.environ, PHALANX_CREDENTIALS=str(run_dir / "credentials" / "operator.json"))

    def operator(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "phalanx", "operator", *args],
            capture_output=True,
            text=True,
            timeout=40,
            env=env,
            cwd=tmp_path,
        )

    try:
        assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]
        settled = wait_for_recording(record, lambda rec: back_since(rec, 0.0), START_BOUND_S)
        assert settled, "the square never settled"
        t_fast = time.time()
        fast = operator("translate", "0.4", "0", "--no-wait")
        assert fast.returncode == 0, fast.stderr
        # the stop once the recording shows the square broken, at most FAST_S after the translation
        wait_for_recording(record, lambda rec: broken_since(rec, t_fast), FAST_S, interval_s=0.2)
        stop = operator("stop")
        assert stop.returncode == 0, stop.stdout + stop.stderr
        t_stop = time.time()
        wait_for_recording(record, lambda rec: back_since(rec, t_stop), RECOVER_S)
        up.popen.send_signal(2)
        up.popen.wait(90)
    finally:
        up.stop()
    rec = read_recording(record)
    e = np.abs(shape_errors(rec)).max(axis=1)
    # from the fast translation on (the recorder's log time is wall time at receipt)
    window = rec.truth.log_time_ns / 1e9 >= t_fast
    lost = any((~tel.tracked).any() for tel in rec.telemetry.values())
    print(
        f"max shape error after the fast translation {e.max() * 1000:.0f} mm; final {e[-20:].max() * 1000:.1f} mm; "
        f"tracks lost: {lost}"
    )
    assert e[window].max() > 0.05  # the fast translation and the abrupt stop broke the square
    assert lost
    assert e[-20:].max() < 0.02  # the last second: back within 2 cm
