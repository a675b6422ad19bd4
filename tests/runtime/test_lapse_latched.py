"""A lapsed lease is latched under ``phalanx up``: kill -9 of the keeper (restarts on) while the
square translates; the robots stop at the lease, and the restarted keeper puts the command in
force back *held*, so nothing moves until an operator sends a new command.

Before, the restarted keeper republished the old translate with its old seq and every robot,
its lease lapsed, took it up again: the square drove off with nobody at the controls.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from phalanx.recording import read_recording
from tests.runtime.helpers import wait_for_recording, wait_until
from tests.runtime.test_up import operator_command
from tests.runtime.test_up_supervision import kill9, log_time, start_up, stop_with_ctrl_c, wait_ticking

pytestmark = pytest.mark.multiprocess

SPEED_M_S = 0.05
STILL_M_S = 0.01
WATCH_S = 6.0
"""How long after the restored keeper's hold the square must stay still [s]."""


def centroid_speed(truth, since_ns: int, until_ns: int) -> np.ndarray:
    """The centroid's speed [m/s] between consecutive truth samples logged in [since, until]."""
    keep = (truth.log_time_ns >= since_ns) & (truth.log_time_ns <= until_ns)
    t = truth.t[keep]
    c = truth.positions[keep].mean(axis=1)
    return np.linalg.norm(np.diff(c, axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)


def run(tmp_path: Path, *verb: str) -> subprocess.CompletedProcess:
    up_log = (tmp_path / "up.log").read_text()
    return subprocess.run(operator_command(up_log, *verb), capture_output=True, text=True, timeout=40, cwd=tmp_path)


def test_a_restarted_keeper_holds_what_was_in_force_and_only_a_new_command_moves_the_robots(tmp_path):
    up, record = start_up(tmp_path, "--duration", "120")  # the upper bound; ended by Ctrl-C
    try:
        wait_ticking(up, tmp_path)
        t_sent = time.time_ns()
        sent = run(tmp_path, "translate", str(SPEED_M_S), "0")
        assert sent.returncode == 0, sent.stdout + sent.stderr

        def moving(rec) -> bool:  # as the recording shows (the recorder flushes about once a second)
            return bool((centroid_speed(rec.truth, t_sent + 2_000_000_000, 2**63 - 1) > 0.8 * SPEED_M_S).sum() > 5)

        assert wait_for_recording(record, moving, 30.0)

        t_kill = kill9(up, "operator")
        assert up.wait_for_log("up restarted name=operator", 20.0), up.log_text()[-3000:]
        op_log = tmp_path / "run" / "logs" / "operator.log"
        assert wait_until(lambda: "operator restored commands=4" in op_log.read_text(), 30.0), op_log.read_text()
        restored = re.search(r"^(.*)operator restored commands=4.*$", op_log.read_text(), re.M)
        t_held = int(log_time(restored[1]) * 1e9)

        # still: from one lease (and a tick) after the kill to WATCH_S after the keeper restored
        # (the lease is 2 s; the keeper's last republish was at most 0.5 s before the kill)
        window = (t_kill + 2_600_000_000, t_held + int(WATCH_S * 1e9))
        assert wait_for_recording(record, lambda rec: rec.truth.log_time_ns[-1] > window[1], 40.0)
        speed = centroid_speed(read_recording(record).truth, *window)
        assert len(speed) > 50 and speed.max() < STILL_M_S, (
            f"moved at {speed.max():.3f} m/s with nobody at the controls"
        )

        # and the operator is told so
        held_seq = int(re.search(r"held seq=(\d+)", restored[0])[1])
        status = run(tmp_path, "status", "--json")
        assert status.returncode == 0, status.stderr
        report = json.loads(status.stdout)
        assert report["in_force"]["held_after_restart"] is True, report
        assert report["in_force"]["label"].startswith("hold after keeper restart (was translate"), report
        assert (report["in_force"]["vx_m_s"], report["in_force"]["vy_m_s"]) == (0.0, 0.0)
        assert {r["sent_seq"] for r in report["robots"].values()} == {held_seq}
        text = run(tmp_path, "status")
        assert "the keeper restarted" in text.stdout and "not moving" in text.stdout, text.stdout

        # a new command (a newer seq from a live operator) moves the square again
        again = run(tmp_path, "translate", str(SPEED_M_S), "0")
        assert again.returncode == 0, again.stdout + again.stderr
        rc, log = stop_with_ctrl_c(up)
    finally:
        up.stop()
    assert "restarts=1 (operator:1)" in log, log[-2000:]
