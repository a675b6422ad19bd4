"""Supervision without a fleet: restart policy and backoff, giving up, parent death, the port
check under TIME_WAIT, --force on a run directory, --agents N for every N >= 3."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from phalanx.errors import InputError
from phalanx.recording.segments import next_segment
from phalanx.runtime.launcher import fleet_overrides, port_free
from phalanx.runtime.session import create_run_dir
from phalanx.runtime.supervisor import (
    PARENT_ENV,
    RestartPolicy,
    Supervisor,
    prepare_run_dir,
    restart_argv,
)
from phalanx.scenario.load import load_scenario
from tests.runtime.helpers import REPO, child_env, free_port, wait_until


@dataclass
class FakeChild:
    name: str
    argv: list[str]
    started_at: float
    returncode: int | None = None
    pid: int = 1


@dataclass
class FakeFleet:
    """What the supervisor uses of a Fleet: check(), spawn(), children, stopping."""

    now: list[float]
    children: dict = field(default_factory=dict)
    dead: list = field(default_factory=list)
    spawned: list = field(default_factory=list)
    stopping: bool = False
    record: Path = Path("/nonexistent/run.mcap")
    snapshot_path: Path | None = None

    def check(self):
        out, self.dead = self.dead, []
        return out

    def spawn(self, name, argv):
        c = FakeChild(name, argv, self.now[0])
        self.children[name] = c
        self.spawned.append((self.now[0], name))
        return c

    def kill(self, name, rc=-9):
        c = self.children[name]
        c.returncode = rc
        self.dead.append(c)


def test_backoff_grows_on_quick_deaths_resets_after_a_healthy_run_and_gives_up_past_the_budget():
    now = [0.0]
    fleet = FakeFleet(now)
    fleet.spawn("agent-1", ["agent"])
    pol = RestartPolicy(
        initial_backoff_s=0.5, factor=2.0, max_backoff_s=3.0, healthy_after_s=10.0, max_restarts=4, window_s=60.0
    )
    sup = Supervisor(fleet, {"agent": pol}, clock=lambda: now[0])
    waits = []
    for _ in range(4):
        died_at = now[0] + 1.0  # each run lasts 1 s: a quick death
        now[0] = died_at
        fleet.kill("agent-1")
        sup.poll()
        while not sup.poll():
            now[0] += 0.05
        waits.append(round(now[0] - died_at, 1))
    assert waits == [0.5, 1.0, 2.0, 3.0]  # 0.5 * 2**k (k quick deaths before), capped at 3 s
    assert sup.restarts == 4 and sup.summary() == "restarts=4 (agent-1:4)"
    now[0] += 1.0
    fleet.kill("agent-1")
    sup.poll()
    assert sup.gave_up() == ["agent-1"]  # the fifth death within 60 s
    now[0] += 100.0
    assert sup.poll() == []
    # a long healthy run resets the backoff
    fleet2 = FakeFleet(now)
    fleet2.spawn("world", ["world"])
    sup2 = Supervisor(fleet2, {"world": pol}, clock=lambda: now[0])
    now[0] += 20.0
    fleet2.kill("world")
    sup2.poll()
    assert sup2.records["world"].due == pytest.approx(now[0] + 0.5)


def test_no_restart_marks_the_dead_as_dead():
    now = [0.0]
    fleet = FakeFleet(now)
    fleet.spawn("world", ["world"])
    sup = Supervisor(fleet, enabled=False, clock=lambda: now[0])
    fleet.kill("world")
    sup.poll()
    now[0] += 60
    assert sup.poll() == [] and sup.gave_up() == ["world"] and sup.restarts == 0


def test_restart_argv_resumes_the_world_from_its_snapshot_and_the_recorder_into_a_new_segment(tmp_path):
    now = [0.0]
    snap = tmp_path / "world.snapshot.json"
    fleet = FakeFleet(now, record=tmp_path / "run.mcap", snapshot_path=snap)
    fleet.spawn("world", ["world", "x.toml", "--snapshot", str(snap)])
    fleet.spawn("recorder", ["record", "--out", str(tmp_path / "run.mcap")])
    assert restart_argv(fleet, "world") == ["world", "x.toml", "--snapshot", str(snap)]  # nothing to resume yet
    snap.write_text("{}")
    assert restart_argv(fleet, "world")[-2:] == ["--resume", str(snap)]
    (tmp_path / "run.mcap").write_bytes(b"x")
    argv = restart_argv(fleet, "recorder")
    # the recorder picks its next segment itself where it can, else the restart names it
    assert argv[-1] in (str(tmp_path / "run.mcap"), str(tmp_path / "run.001.mcap"))
    assert next_segment(tmp_path / "run.mcap") == tmp_path / "run.001.mcap"
    (tmp_path / "run.001.mcap").write_bytes(b"x")
    assert next_segment(tmp_path / "run.mcap") == tmp_path / "run.002.mcap"


@pytest.mark.multiprocess
def test_a_child_gets_sigterm_when_its_launcher_is_killed_with_sigkill(tmp_path):
    """The real thing: a launcher process starts ``python -m phalanx`` (which adopts parent
    death first), the launcher is SIGKILLed, and the child stops by itself on SIGTERM."""
    log = tmp_path / "child.log"
    launcher = (
        "import os, subprocess, sys, time\n"
        f"env = dict(os.environ, {PARENT_ENV}=str(os.getpid()))\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'phalanx', 'router', '--run-dir', {str(tmp_path / 'run')!r}],"
        f" stdout=open({str(log)!r}, 'wb'), stderr=subprocess.STDOUT, env=env, start_new_session=True)\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    env = child_env()
    create_run_dir("test", [1, 2, 3], f"tcp/127.0.0.1:{free_port()}", path=tmp_path / "run")
    parent = subprocess.Popen([sys.executable, "-c", launcher], stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)
    child = int(parent.stdout.readline())
    try:
        assert wait_until(lambda: "router listening" in log.read_text(), 20.0), log.read_text()
        parent.kill()
        parent.wait(5)
        gone = wait_until(lambda: not _alive(child), 10.0)
        assert gone, f"child {child} outlived its launcher"
        assert "stopping (signal SIGTERM)" in log.read_text()
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
        parent.stdout.close()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


TCP_FIN_WAIT2, TCP_TIME_WAIT = "05", "06"
"""Connection states as ``/proc/net/tcp`` writes them (hex)."""


def tcp_states(port: int) -> set[str]:
    """The states of the loopback connections whose local end is ``port`` (``/proc/net/tcp``)."""
    states = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if int(local.split(":")[1], 16) == port:
            states.add(state)
    return states


def test_port_check_tolerates_time_wait():
    """A port whose last connection is in TIME_WAIT (the router closed it first) is free for a
    new router (which binds with SO_REUSEADDR); the old check said 'in use'."""
    port = free_port()
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    cli = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    conn.close()  # the server side closes first: its end goes to TIME_WAIT
    srv.close()
    assert wait_until(lambda: TCP_FIN_WAIT2 in tcp_states(port), 10.0), tcp_states(port)  # the client acked the FIN
    cli.close()
    assert wait_until(lambda: TCP_TIME_WAIT in tcp_states(port), 10.0), tcp_states(port)
    plain = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        with pytest.raises(OSError):
            plain.bind(("127.0.0.1", port))  # the old check's bind: TIME_WAIT trips it
    finally:
        plain.close()
    assert port_free(port)
    # a port with a live listener is still in use
    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        assert not port_free(busy.getsockname()[1])
    finally:
        busy.close()


def test_force_reuses_an_old_run_dir_and_refuses_anything_else(tmp_path):
    run = tmp_path / "run"
    create_run_dir("paper", [1, 2, 3, 4], "tcp/127.0.0.1:7447", path=run)
    (run / "logs").mkdir()
    (run / "logs" / "old.log").write_text("old")
    with pytest.raises(InputError, match="pass --force to reuse it"):
        prepare_run_dir(run, force=False)
    assert prepare_run_dir(run, force=True) == run
    assert list(run.iterdir()) == []
    create_run_dir("paper", [1, 2, 3, 4], "tcp/127.0.0.1:7447", path=run)  # the new run goes in
    other = tmp_path / "mine"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    with pytest.raises(InputError, match="not a Phalanx run directory"):
        prepare_run_dir(other, force=True)
    assert (other / "precious.txt").read_text() == "keep"
    assert prepare_run_dir(tmp_path / "new", force=False) == tmp_path / "new"
    assert prepare_run_dir(None, force=True) is None


@pytest.mark.parametrize("n", range(3, 17))
def test_agents_n_gives_a_rigid_fleet_of_n_robots_from_the_default_scenario(n):
    overrides = fleet_overrides(None, [], n)
    scn = load_scenario(None, overrides)
    assert scn.n == n and [r.id for r in scn.robots] == list(range(1, n + 1))
    if n <= 4:  # the paper's per-robot biases are kept for the robots that remain
        paper = load_scenario(None)
        assert [r.range_bias_m for r in scn.robots] == [r.range_bias_m for r in paper.robots[:n]]


def test_agents_below_three_is_refused():
    with pytest.raises(InputError, match="at least 3"):
        fleet_overrides(None, [], 2)


@pytest.mark.multiprocess
@pytest.mark.parametrize(
    "content, expect",
    [
        (None, "cannot read a world snapshot"),
        ('{"fleet": "paper", "time": 1.0, "positions": [[0, 0]]}', "needs 4 finite positions"),
        ('{"fleet": "other", "time": 1.0, "positions": [[0, 0], [1, 0], [1, 1], [0, 1]]}', "snapshot of fleet 'other'"),
    ],
)
def test_world_resume_from_a_bad_snapshot_is_one_line_and_exit_2(tmp_path, content, expect):
    snap = tmp_path / "snap.json"
    if content is not None:
        snap.write_text(content)
    out = subprocess.run(
        [sys.executable, "-m", "phalanx", "world", "--credentials", str(tmp_path / "none.json"), "--resume", str(snap)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert out.returncode == 2, out.stderr
    assert expect in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
