"""Ctrl-C to ``phalanx up ... 2>&1 | tee up.log``: SIGINT reaches the whole foreground process
group, so tee dies first and every later write of ``up`` goes to a closed pipe. The run must end
as it does without the pipe: the same exit status, the same verdict, ``up.json`` written, the
report too. Two real runs of the paper's square, each stopped by SIGINT to its process group as a
terminal's Ctrl-C does (a pipe to a real ``tee``, and a plain log file)."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
from pathlib import Path

import pytest

from tests.runtime.helpers import REPO, child_env, up_argv, wait_until

pytestmark = pytest.mark.multiprocess

SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
RUNNING_BOUND_S = 90.0
"""Router, recorder, world, operator and four agents up, and 10 s of their status."""
STOP_BOUND_S = 60.0
HEALTHY_LINE = re.compile(r"up status t=(1\d|[2-9]\d)\.\d alive=8/8 .* tracked=(\d+)/\2 stale=0 true_shape_error_mm=\d")
"""A status line from 10 s on: every process alive, every neighbour tracked, no robot stale."""


def piped_up_argv(tmp_path: Path, name: str) -> list[str]:
    return up_argv(tmp_path / name, tmp_path / f"{name}.mcap", "--duration", "300", scenario=SCENARIO)


def ctrl_c(leader: subprocess.Popen, log: Path, procs: list[subprocess.Popen]) -> None:
    """Wait (bounded) until the fleet has reported a healthy status line (:data:`HEALTHY_LINE`), then
    SIGINT to the process group, as a terminal's Ctrl-C; then wait (bounded) for every process."""
    try:
        seen = wait_until(
            lambda: (
                (log.exists() and HEALTHY_LINE.search(log.read_text(errors="replace")) is not None)
                or leader.poll() is not None
            ),
            RUNNING_BOUND_S,
            0.2,
        )
        assert seen and leader.poll() is None, log.read_text(errors="replace")[-3000:] if log.exists() else "no log"
        os.killpg(leader.pid, signal.SIGINT)
        for p in procs:
            p.wait(STOP_BOUND_S)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)


def summary(run_dir: Path) -> dict:
    data = json.loads((run_dir / "up.json").read_text())
    return {"exit_code": data["exit"], "healthy": data["healthy"], "reasons": data["reasons"]}


def test_ctrl_c_through_a_pipe_ends_as_it_does_without(tmp_path):
    env = child_env()
    # `up 2>&1 | tee` run by a shell that leads the process group, as a terminal's job; the
    # shell notes up's own exit status (bash goes on after a child that handled SIGINT itself)
    piped_log, rc_file = tmp_path / "piped.log", tmp_path / "piped.rc"
    line = f"{{ {shlex.join(piped_up_argv(tmp_path, 'piped'))} 2>&1; echo $? > {shlex.quote(str(rc_file))}; }} | tee {shlex.quote(str(piped_log))} > /dev/null"
    shell = subprocess.Popen(["bash", "-c", line], cwd=REPO, env=env, start_new_session=True)
    ctrl_c(shell, piped_log, [shell])
    piped_text = piped_log.read_text(errors="replace")
    assert "up stopping" not in piped_text  # tee died of the Ctrl-C first: nothing after it reached the log
    assert wait_until(rc_file.exists, STOP_BOUND_S), piped_text[-3000:]
    piped_rc = int(rc_file.read_text())

    plain_log = tmp_path / "plain.log"
    with open(plain_log, "wb") as out:
        plain = subprocess.Popen(
            piped_up_argv(tmp_path, "plain"),
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env=env,
            start_new_session=True,
        )
        ctrl_c(plain, plain_log, [plain])
    plain_text = plain_log.read_text(errors="replace")
    assert "verdict" in plain_text

    piped, alone = summary(tmp_path / "piped"), summary(tmp_path / "plain")
    assert piped_rc == piped["exit_code"], piped_text[-3000:]
    assert plain.returncode == alone["exit_code"], plain_text[-3000:]
    assert piped == alone, (piped, alone)
    for name in ("piped", "plain"):
        assert (tmp_path / f"{name}.report.json").exists(), name  # the report written despite the closed pipe
