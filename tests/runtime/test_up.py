"""``phalanx up`` as a user runs it: one OS process that starts the fleet, ends it, reports.

Two real runs of the paper's square on loopback, each bounded in time:

- to the end of ``--duration``, asked for the command in force with the operator command
  line it prints: exit 0, every child stopped by SIGINT with status 0, the recording
  finished and its report written;
- an agent killed mid-run with ``--no-restart``, then Ctrl-C (SIGINT) to ``phalanx up``: the
  death is seen and logged, everything else still stops cleanly, the report is still written,
  and the exit status is 1 (the verdict: a process dead).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.recording import read_recording
from phalanx.runtime import fleets
from tests.runtime.helpers import CONDITION_BOUND_S, REPO, Process, up_argv, wait_for_recording, wait_until

pytestmark = pytest.mark.multiprocess

SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
START_BOUND_S = 40.0
"""Router, recorder, world, operator and four agents up and ticking on a loaded 2-core machine."""
STOP_BOUND_S = 45.0
"""Duration end or SIGINT to exit: staged stops (each bounded by 5 + 2 + 2 s) and the report."""
CHILDREN = ("router", "recorder", "world", "operator", "agent-1", "agent-2", "agent-3", "agent-4")


def start_up(tmp_path: Path, *args: str, record: Path | None = None) -> tuple[Process, Path]:
    """``phalanx up`` of the paper's square in ``tmp_path/run`` on a free port, not yet waited for;
    the recording goes to ``record`` (default ``tmp_path/run.mcap``)."""
    record = tmp_path / "run.mcap" if record is None else record
    argv = up_argv(tmp_path / "run", record, *args, scenario=SCENARIO)
    return Process(argv, tmp_path / "up.log"), record


def wait_for_exit(up: Process, timeout_s: float, what: str) -> tuple[int, str]:
    """Wait (bounded) for ``phalanx up`` to exit; returns its status and its whole log."""
    assert wait_until(lambda: up.popen.poll() is not None, timeout_s, 0.2), (
        f"phalanx up did not {what}:\n{up.log_text()[-3000:]}"
    )
    return up.stop(), up.log_text()


def stop_lines(log: str) -> dict[str, tuple[str, str]]:
    """``name -> (rc, how)`` from the launcher's ``up stopped`` lines."""
    return {m[1]: (m[2], m[3]) for m in re.finditer(r"up stopped name=(\S+) rc=(\S+) how=(\S+)", log)}


def started_pids(log: str) -> dict[str, int]:
    return {m[1]: int(m[2]) for m in re.finditer(r"up started name=(\S+) pid=(\d+)", log)}


def check_recording_and_report(record: Path) -> dict:
    rec = read_recording(record)
    assert sorted(rec.telemetry) == [1, 2, 3, 4]
    assert all(len(series) > 10 for series in rec.telemetry.values())
    report = json.loads(record.with_suffix(".report.json").read_text())
    assert report["robots"] == 4 and len(report["edges"]) == 5
    return report


def operator_command(log: str, *verb: str) -> list[str]:
    """The operator command line ``phalanx up`` printed for its run, with ``verb``."""
    m = re.search(r"up operator commands: (.*?) translate 0.1 0", log)
    assert m, "phalanx up did not print how to reach its operator"
    argv = shlex.split(m[1])
    assert argv[:2] == ["phalanx", "operator"]
    return [sys.executable, "-m", "phalanx", *argv[1:], *verb]


def test_up_runs_to_its_duration_stops_every_process_cleanly_and_reports(tmp_path):
    up, record = start_up(tmp_path, "--duration", "20")
    try:
        assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]
        status = subprocess.run(
            operator_command(up.log_text(), "status"), capture_output=True, text=True, timeout=20, cwd=tmp_path
        )
        assert status.returncode == 0, status.stderr
        assert "label='stop'" in status.stdout, status.stdout  # the keeper's command in force
        # phalanx ps and logs see it from outside: every process running, the world's own log
        run = (tmp_path / "run").resolve()

        def listed():
            return next((f for f in fleets.running() if f.run_dir.resolve() == run), None)

        assert wait_until(
            lambda: (
                (f := listed()) is not None
                and sorted(f.processes) == sorted(CHILDREN)
                and all(p["alive"] for p in f.processes.values())
            ),
            10.0,
        ), listed()
        assert listed().pid == up.popen.pid
        world_log = CliRunner().invoke(app, ["logs", "world", "--run-dir", str(run)])
        assert world_log.exit_code == 0 and "world" in world_log.stdout
        rc, log = wait_for_exit(up, START_BOUND_S + 20 + STOP_BOUND_S, "end by itself")
    finally:
        up.stop()
    assert listed() is None  # it took its entry with it
    assert rc == 0, log[-3000:]
    assert "up done exit=0 died=0 unclean=0" in log
    assert re.search(r"up status t=\d+\.\d alive=8/8 ticks=[1-9]", log), "no status line with all 8 alive"
    stops = stop_lines(log)
    assert sorted(stops) == sorted(CHILDREN)
    assert all(v == ("0", "SIGINT") for v in stops.values()), stops
    report = check_recording_and_report(record)
    assert report["final_shape_error_m"] < 0.02
    assert "settling" in log  # the printed summary


def test_up_reports_a_dead_agent_stops_the_rest_on_ctrl_c_and_exits_1(tmp_path):
    up, record = start_up(tmp_path, "--duration", "120", "--no-restart")
    try:
        assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]
        # every robot's telemetry recorded, the victim's too (what check_recording_and_report
        # asks of the file): on a loaded machine a process is alive long before it ticks
        recorded = wait_for_recording(
            record, lambda rec: all(len(rec.telemetry.get(r, ())) > 10 for r in (1, 2, 3, 4)), START_BOUND_S
        )
        assert recorded, up.log_text()[-3000:]
        victim = started_pids(up.log_text())["agent-2"]
        os.kill(victim, signal.SIGKILL)
        assert up.wait_for_log("up died name=agent-2 rc=-9", CONDITION_BOUND_S), up.log_text()[-3000:]
        assert up.wait_for_log("alive=7/8", CONDITION_BOUND_S), up.log_text()[-3000:]
        up.popen.send_signal(signal.SIGINT)
        rc, log = wait_for_exit(up, STOP_BOUND_S, "stop on SIGINT")
    finally:
        up.stop()
    assert rc == 1, log[-3000:]
    assert "up stopping (signal SIGINT)" in log
    assert "up done exit=1 died=1 unclean=0" in log
    assert "up verdict UNHEALTHY" in log and "process dead: agent-2" in log
    stops = stop_lines(log)
    assert "agent-2" not in stops  # it died; it was not stopped
    assert sorted(stops) == sorted(c for c in CHILDREN if c != "agent-2")
    assert all(v == ("0", "SIGINT") for v in stops.values()), stops
    check_recording_and_report(record)


def test_a_second_session_with_an_agents_credentials_is_refused_and_the_fleet_runs_on(tmp_path):
    """Under ``up``, the whole of agent-1's credentials file opens no second session while the
    agent lives (its session id is bound at the router), and the fleet ends healthy; a session
    with the password alone is named in the status and the verdict (tests/runtime/test_one_session.py)."""
    import zenoh

    from phalanx.runtime.session import open_client

    up, _ = start_up(tmp_path, "--duration", "16", "--no-restart")
    try:
        assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]
        with pytest.raises(zenoh.ZError):
            with open_client(tmp_path / "run" / "credentials" / "agent-1.json", connect_timeout_ms=5000):
                pass
        rc, log = wait_for_exit(up, START_BOUND_S + 16 + STOP_BOUND_S, "end by itself")
    finally:
        up.stop()
    assert "verdict healthy" in log, log[-3000:]
    assert rc == 0
