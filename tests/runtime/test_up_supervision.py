"""``phalanx up`` survives every single-process fault: kill -9 of an agent, the world, the
router, the keeper, the recorder, and of the launcher itself; and it tells the truth at the end.

Each test is one real run on loopback, bounded in time (``--duration`` is only the upper
bound: once the fleet shows it is back after the last fault, the test stops the run with Ctrl-C,
SIGINT, which ends it as the duration would); the fleet afterwards is checked from the
recording (truth) and from the launcher's own lines:

- agent: restarted, tracking all its neighbours with edge errors within 20 mm within 20 s;
- world: restarted from its last snapshot (world time and positions continue, not the
  scenario's start);
- router: every client (the agents, the world, the launcher's monitor) heard again within
  3 s of the new router listening;
- keeper: the command in force is restored after its restart, held (a new seq, stopped: the
  lapse is latched, tests/runtime/test_lapse_latched.py);
- recorder: the restart writes the next segment (``run.001.mcap``), which holds truth and every robot;
- launcher SIGKILL: every child stops within 10 s;
- an unhealthy end (a robot far from its place: tracks lost, shape off) exits 1 with the reasons.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from phalanx.recording import read_recording
from phalanx.runtime.session import create_run_dir
from phalanx.scenario.load import load_scenario
from tests.runtime.helpers import CONDITION_BOUND_S, REPO, Process, free_port, wait_for_recording, wait_until
from tests.runtime.test_up import SCENARIO, START_BOUND_S, STOP_BOUND_S, operator_command, wait_for_exit
from tests.runtime.test_up import start_up as start_up_in

pytestmark = pytest.mark.multiprocess

RECONVERGE_S = 20.0
RECONNECT_S = 3.0
BAND_M = 0.02
STRAGGLER_NS = 200_000_000
"""A sample received this soon after a kill [ns] may still be the killed process's."""


def start_up(tmp_path: Path, *args: str) -> tuple[Process, Path]:
    """``phalanx up`` as test_up starts it, recording inside the run directory (where a restarted
    recorder writes its next segment)."""
    return start_up_in(tmp_path, *args, record=tmp_path / "run" / "run.mcap")


def pids(log: str) -> dict[str, int]:
    """The current pid of every child (the last ``started`` or ``restarted`` line wins)."""
    return {m[1]: int(m[2]) for m in re.finditer(r"up (?:re)?started name=(\S+) pid=(\d+)", log)}


def log_time(line: str) -> float:
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def kill9(up: Process, name: str) -> int:
    """SIGKILL child ``name``; returns the wall time [ns] of the kill."""
    pid = pids(up.log_text())[name]
    t = time.time_ns()
    os.kill(pid, signal.SIGKILL)
    return t


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def shape_error(scn, positions: np.ndarray) -> np.ndarray:
    """Largest | |p_i - p_j| - d_ij | over the edges (T,) [m], written out independently."""
    worst = np.zeros(len(positions))
    for (i, j), d in zip(scn.edges, scn.distances_m):
        dist = np.hypot(*(positions[:, i - 1] - positions[:, j - 1]).T)
        worst = np.maximum(worst, np.abs(dist - d))
    return worst


STATUS = re.compile(
    r"up status t=\S+ alive=(\d+)/(\d+) ticks=\d+ worst_edge_error_mm=(\S+) tracked=(\d+)/(\d+) stale=(\d+) "
    r"true_shape_error_mm=(\S+)"
)


def fleet_back(log: str, after: str, lines: int = 2) -> bool:
    """At least ``lines`` status lines after the line with ``after``, the last ``lines`` of them
    with every process alive, every track held, nothing stale and both the reported and the
    true shape errors within the band."""
    if after not in log:
        return False
    found = STATUS.findall(log.split(after, 1)[1])
    if len(found) < lines:
        return False
    for alive_n, total, worst, tracked, expected, stale, true_err in found[-lines:]:
        if alive_n != total or tracked != expected or stale != "0":
            return False
        if not (float(worst) < BAND_M * 1e3 and float(true_err) < BAND_M * 1e3):  # "nan" is not back
            return False
    return True


def stop_with_ctrl_c(up: Process) -> tuple[int, str]:
    """SIGINT to ``phalanx up``, as Ctrl-C; waits (bounded) for its exit, returns status and log."""
    up.popen.send_signal(signal.SIGINT)
    return wait_for_exit(up, STOP_BOUND_S, "stop on SIGINT")


def wait_ticking(up: Process, tmp_path: Path) -> None:
    assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]

    def started(a: int) -> bool:
        agent_log = tmp_path / "run" / "logs" / f"agent-{a}.log"
        return agent_log.exists() and f"agent {a} started" in agent_log.read_text()

    for a in (1, 2, 3, 4):
        assert wait_until(lambda a=a: started(a), START_BOUND_S)
    assert up.wait_for_log("tracked=10/10 stale=0", START_BOUND_S), up.log_text()[-3000:]


def test_a_killed_agent_and_a_killed_world_are_restarted_and_the_fleet_resumes(tmp_path):
    up, record = start_up(tmp_path, "--duration", "120")  # the upper bound; ended by Ctrl-C once back
    try:
        wait_ticking(up, tmp_path)
        assert wait_until((tmp_path / "run" / "world.snapshot.json").exists, CONDITION_BOUND_S)
        t_agent = kill9(up, "agent-2")
        assert up.wait_for_log("up restarted name=agent-2", CONDITION_BOUND_S), up.log_text()[-3000:]
        # the fleet back after the agent's restart (a status line in the band) before the world goes
        back = wait_until(lambda: fleet_back(up.log_text(), "up restarted name=agent-2", lines=1), 45.0, 0.25)
        assert back, up.log_text()[-3000:]
        t_world = kill9(up, "world")
        assert up.wait_for_log("up restarted name=world", CONDITION_BOUND_S), up.log_text()[-3000:]
        assert "resume=" in up.log_text().split("up restarted name=world")[1].split("\n")[0]
        # the fleet back (two status lines, 5 s apart, in the band) well within the duration, then Ctrl-C
        back = wait_until(lambda: fleet_back(up.log_text(), "up restarted name=world"), 45.0, 0.25)
        assert back, up.log_text()[-3000:]
        rc, log = stop_with_ctrl_c(up)
    finally:
        up.stop()
    assert "up stopping (signal SIGINT)" in log, log[-3000:]
    assert "restarts=2 (agent-2:1 world:1)" in log
    assert "up verdict healthy" in log, log[-3000:]
    assert rc == 0, log[-3000:]
    world_log = (tmp_path / "run" / "logs" / "world.log").read_text()
    assert "world resumed from=" in world_log

    rec = read_recording(record)
    scn = load_scenario(SCENARIO)
    truth = rec.truth
    # the world resumed from its snapshot: world time and positions go on across the gap
    before = np.flatnonzero(truth.log_time_ns < t_world)[-1]
    # the restarted world's first sample (one the killed world sent just before its kill can
    # still arrive just after it; a restart takes longer than this margin)
    after = np.flatnonzero(truth.log_time_ns > t_world + STRAGGLER_NS)[0]
    # not the scenario's start: a fresh world would begin at 0 s, the resumed one within its
    # snapshot period (1 s) of where the killed one was (the kill comes once the fleet is back
    # from the agent's restart, some seconds in, not at a fixed time)
    assert truth.t[before] > 3.0 and truth.t[after] > 1.5
    assert truth.t[before] - 1.2 <= truth.t[after] <= truth.t[before] + 0.1
    jump = np.linalg.norm(truth.positions[after] - truth.positions[before], axis=1)
    assert np.all(jump < 0.02), jump
    assert truth.t[after] > truth.t[before] - 1.2 and np.all(np.diff(truth.t[after:]) > 0)

    # the agent re-converged: robot 2 tracks every neighbour with |e| < 20 mm within 20 s of its kill
    tel = rec.telemetry[2]
    restarted = tel.log_time_ns > t_agent
    ok = restarted & np.all(tel.tracked, axis=1) & np.all(np.abs(np.nan_to_num(tel.errors, nan=1.0)) < BAND_M, axis=1)
    assert ok.any(), "robot 2 never re-converged"
    first_ok = tel.log_time_ns[np.flatnonzero(ok)[0]]
    assert (first_ok - t_agent) / 1e9 < RECONVERGE_S
    # the true shape, from the recorded truth, within the band at the end
    err = shape_error(scn, truth.positions)
    assert err[-20:].max() < BAND_M, err[-20:].max()
    report = json.loads(record.with_suffix(".report.json").read_text())
    assert report["final_shape_error_m"] < BAND_M


def test_router_keeper_and_recorder_killed_are_restarted_clients_reconnect_and_the_command_stays(tmp_path):
    up, record = start_up(tmp_path, "--duration", "120")  # the upper bound; ended by Ctrl-C once back
    try:
        wait_ticking(up, tmp_path)
        # a command in force that is not the initial stop
        sent = subprocess.run(
            operator_command(up.log_text(), "rotate", "0.5"), capture_output=True, text=True, timeout=30, cwd=tmp_path
        )
        assert sent.returncode == 0, sent.stderr
        seq = int(re.search(r"sent seq=(\d+)", sent.stdout)[1])
        # the keeper has saved the rotation (every 0.5 s) for its restart below
        state = tmp_path / "run" / "operator.state.json"
        assert wait_until(lambda: keeper_saved(state, seq), CONDITION_BOUND_S), state.read_text()

        kill9(up, "router")
        assert up.wait_for_log("up restarted name=router", CONDITION_BOUND_S), up.log_text()[-3000:]
        assert up.wait_for_log("up reconnected after router restart", 30.0), up.log_text()[-3000:]
        m = re.search(r"up reconnected after router restart clients=(\d+) in_s=([\d.]+)", up.log_text())
        assert int(m[1]) == 5  # 4 agents and the world, heard by the launcher's own (reconnected) session
        assert float(m[2]) <= RECONNECT_S, m[0]

        kill9(up, "operator")
        assert up.wait_for_log("up restarted name=operator", CONDITION_BOUND_S), up.log_text()[-3000:]
        op_log = tmp_path / "run" / "logs" / "operator.log"
        assert wait_until(lambda: "operator restored commands=4" in op_log.read_text(), 20.0), op_log.read_text()
        status = subprocess.run(
            operator_command(up.log_text(), "status", "--json"),
            capture_output=True,
            text=True,
            timeout=30,
            cwd=tmp_path,
        )
        assert status.returncode == 0, status.stderr
        held = json.loads(status.stdout)["robots"]
        assert {int(r) for r in held} == {1, 2, 3, 4}
        # restored held, not moving: a new seq, labelled with what it holds
        assert all(c["label"].startswith("hold after keeper restart (was rotate") for c in held.values()), held
        seq = held["1"]["sent_seq"]
        assert all(c["sent_seq"] == seq for c in held.values()), held
        t_restored = time.time_ns()

        t_rec = kill9(up, "recorder")
        assert up.wait_for_log("up restarted name=recorder", CONDITION_BOUND_S), up.log_text()[-3000:]
        # the new segment (flushed about once a second) holding what is checked below, then Ctrl-C
        segment = record.with_name("run.001.mcap")
        held = wait_for_recording(segment, lambda rec: segment_holds(rec, max(t_restored, t_rec), seq), 45.0)
        assert held, up.log_text()[-3000:]
        rc, log = stop_with_ctrl_c(up)
    finally:
        up.stop()
    assert "up stopping (signal SIGINT)" in log, log[-3000:]
    assert "restarts=3 (operator:1 recorder:1 router:1)" in log, log[-2000:]
    summary = json.loads((tmp_path / "run" / "up.json").read_text())
    assert summary["restarts"] == {"operator": 1, "recorder": 1, "router": 1}
    assert len(summary["router_reconnect_s"]) == 1 and summary["router_reconnect_s"][0] <= RECONNECT_S
    # the exit status is the verdict's (the first segment was cut by kill -9)
    assert (rc == 0) == ("up verdict healthy" in log), log[-2000:]
    rec = read_recording(segment)
    assert len(rec.truth.t) > 100
    assert sorted(rec.telemetry) == [1, 2, 3, 4]
    for r, tel in rec.telemetry.items():
        after = tel.log_time_ns > max(t_restored, t_rec)
        assert after.sum() > 20
        assert np.all(tel.operator_seq[after] == seq), (r, set(tel.operator_seq[after]))


def keeper_saved(state: Path, seq: int) -> bool:
    """Whether the keeper's state file holds command ``seq`` for all four robots."""
    try:
        commands = json.loads(state.read_text())["commands"]
    except (OSError, ValueError, KeyError):
        return False
    return len(commands) == 4 and all(c.get("seq") == seq for c in commands)


def segment_holds(rec, since_ns: int, seq: int) -> bool:
    """More than 100 truth samples, and more than 20 telemetry samples of every robot after
    ``since_ns`` each with operator command ``seq`` (what the test above asserts at the end)."""
    if len(rec.truth.t) <= 100 or sorted(rec.telemetry) != [1, 2, 3, 4]:
        return False
    for tel in rec.telemetry.values():
        after = tel.log_time_ns > since_ns
        if after.sum() <= 20 or not np.all(tel.operator_seq[after] == seq):
            return False
    return True


def test_children_die_with_the_launcher_on_sigkill_restarted_ones_too(tmp_path):
    up, _ = start_up(tmp_path, "--duration", "120")
    try:
        assert up.wait_for_log("alive=8/8", START_BOUND_S), up.log_text()[-3000:]
        kill9(up, "agent-3")  # the old finding: a restarted agent outlived `up`
        assert up.wait_for_log("up restarted name=agent-3", CONDITION_BOUND_S), up.log_text()[-3000:]
        children = pids(up.log_text())  # the agents' template (they are forked from it) dies with up too
        assert sorted(children) == sorted(
            ["router", "recorder", "world", "operator", "agent-template", *(f"agent-{k}" for k in range(1, 5))]
        )
        assert wait_until(lambda: alive(children["agent-3"]), CONDITION_BOUND_S)
        up.popen.kill()
        up.popen.wait(5)
        gone = wait_until(lambda: not any(alive(p) for p in children.values()), 10.0, 0.1)
        assert gone, {n: p for n, p in children.items() if alive(p)}
    finally:
        for p in pids(up.log_text()).values():
            if alive(p):
                os.kill(p, signal.SIGKILL)
        up.stop()


def test_an_unhealthy_end_exits_1_with_its_reasons(tmp_path):
    """Robot 2 starts 3 m from its place, beyond any re-acquisition gate (at most 1 m): its
    neighbours are never found where expected, the tracks stay lost and the shape is far off.
    The old `up` exited 0 here."""
    up, _ = start_up(tmp_path, "--duration", "15", "--set", "robots.2.position_m=[3.5, -2.0]")
    try:
        rc, log = wait_for_exit(up, START_BOUND_S + 15 + STOP_BOUND_S, "end by itself")
    finally:
        up.stop()
    assert rc == 1, log[-3000:]
    verdict = re.search(r"up verdict UNHEALTHY: (.*)", log)
    assert verdict, log[-3000:]
    assert "tracks lost" in verdict[1] or "beyond the 20 mm band" in verdict[1]
    assert "healthy=no" in log
    summary = json.loads((tmp_path / "run" / "up.json").read_text())
    assert summary["exit"] == 1 and summary["healthy"] is False and summary["reasons"]
    assert summary["status"]["true_error_mm"] > 20.0


def test_agents_3_into_a_reused_run_dir_with_force(tmp_path):
    run = tmp_path / "run"
    create_run_dir("paper", [1, 2, 3, 4], "tcp/127.0.0.1:7447", path=run)
    refused = subprocess.run(
        [sys.executable, "-m", "phalanx", "up", "--agents", "3", "--run-dir", str(run), "--port", str(free_port())],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert refused.returncode == 2 and "pass --force to reuse it" in refused.stderr, refused.stderr
    up, record = start_up(tmp_path, "--agents", "3", "--force", "--duration", "60")  # ended by Ctrl-C
    try:
        assert up.wait_for_log("alive=7/7", START_BOUND_S), up.log_text()[-3000:]
        # the three robots recorded (what is checked below), then Ctrl-C
        recorded = wait_for_recording(record, lambda rec: sorted(rec.telemetry) == [1, 2, 3], START_BOUND_S)
        assert recorded, up.log_text()[-3000:]
        rc, log = stop_with_ctrl_c(up)
    finally:
        up.stop()
    assert "up stopping (signal SIGINT)" in log, log[-3000:]
    assert "fleet=paper robots=3" in log
    assert (rc == 0) == ("up verdict healthy" in log)
    assert sorted(read_recording(record).telemetry) == [1, 2, 3]


def test_three_runs_in_a_row_on_one_port(tmp_path):
    """The third of three back-to-back runs on one port used to say the port was in use (the
    check tripped on the previous run's TIME_WAIT connections)."""
    port = str(free_port())
    for k in range(3):
        argv = [
            sys.executable,
            "-m",
            "phalanx",
            "up",
            str(SCENARIO),
            "--port",
            port,
            "--run-dir",
            str(tmp_path / f"run{k}"),
            "--no-scans",
            "--no-report",
            "--duration",
            "6",
        ]
        up = Process(argv, tmp_path / f"up{k}.log")
        try:
            rc, log = wait_for_exit(up, START_BOUND_S + 6 + STOP_BOUND_S, "end by itself")
        finally:
            up.stop()
        assert "is in use" not in log, log[-2000:]
        assert "up started name=agent-4" in log, log[-2000:]
        assert re.search(r"up done exit=\d", log), log[-2000:]
