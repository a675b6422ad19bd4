"""``phalanx ps`` and ``phalanx logs``: the registry of running fleets, their state files and logs.

The registry and follow are driven directly (a registration under this test's own pid, a log
written as it is followed); tests/runtime/test_up.py's process tests run the real ``up``.
"""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.errors import InputError
from phalanx.runtime import fleets

NO_SUCH_PID = 2**22 + 17  # above Linux's largest pid_max: never a running process


@pytest.fixture
def registry(tmp_path, monkeypatch):
    where = tmp_path / "fleets"
    monkeypatch.setenv("PHALANX_FLEETS", str(where))
    return where


def _run_dir(tmp_path, roles=("router", "world", "agent-1")):
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    for role in roles:
        (run / "logs" / f"{role}.log").write_text(f"{role} line 1\n{role} line 2\n")
    return run


def test_a_running_up_is_listed_with_its_processes_and_a_dead_one_is_dropped(registry, tmp_path):
    run = _run_dir(tmp_path)
    mine = fleets.Registration("paper", run, 7447)
    mine.update({"world": {"pid": 11, "alive": True, "restarts": 2}, "agent-1": {"pid": 12, "alive": False}}, 3.0, 60.0)
    gone = fleets.Registration("other", run, 7448, pid=NO_SUCH_PID)
    [found] = fleets.running()
    assert (found.pid, found.fleet, found.run_dir, found.port) == (os.getpid(), "paper", run, 7447)
    assert found.processes["world"] == {"pid": 11, "alive": True, "restarts": 2}
    assert not gone.entry.exists()  # removed by running()
    text = "\n".join(found.lines())
    assert "fleet paper" in text and "3/60 s" in text and "restarts 2" in text and "dead" in text
    out = CliRunner().invoke(app, ["ps", "--json"])
    assert out.exit_code == 0 and json.loads(out.stdout)["fleets"] == [found.to_json()]
    mine.close()
    assert fleets.running() == [] and "no fleet running" in CliRunner().invoke(app, ["ps"]).stdout


def test_logs_prints_a_roles_log_and_names_the_roles_there_are(registry, tmp_path):
    run = _run_dir(tmp_path)
    reg = fleets.Registration("paper", run, 7447)
    try:
        out = CliRunner().invoke(app, ["logs", "world"])  # the one running fleet
        assert out.exit_code == 0 and out.stdout == "world line 1\nworld line 2\n"
        assert (
            CliRunner().invoke(app, ["logs", "agent-1", "-n", "1", "--run-dir", str(run)]).stdout == "agent-1 line 2\n"
        )
        bad = CliRunner().invoke(app, ["logs", "agent-9"])
        assert bad.exit_code == 2 and "agent-1, router, world" in bad.output
        fleets.Registration("second", run, 7448, pid=os.getppid())
        with pytest.raises(InputError, match="2 fleets are running"):
            fleets.log_file("world")
    finally:
        reg.close()
    with pytest.raises(InputError, match="no fleet is running"):
        fleets.log_file("world", fleets=[])


def test_follow_prints_what_is_written_while_the_fleet_runs_and_what_it_wrote_last(tmp_path):
    log = tmp_path / "world.log"
    log.write_text("started\n")
    written = ["tick 1\n", "tick 2\nhalf a li", "ne\nlast words"]
    seen: list[str] = []

    def sleep(_s):  # the world writes between two polls
        if written:
            with open(log, "a") as f:
                f.write(written.pop(0))

    fleets.follow(log, seen.append, keep_going=lambda: bool(written), sleep=sleep)
    assert seen == ["started", "tick 1", "tick 2", "half a line", "last words"]
