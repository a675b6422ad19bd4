"""The paper's square as separate OS processes on loopback: one fleet run, many proofs.

One module-scoped run (about 50 s of wall time on an idle machine) of router, recorder, world, operator keeper and
four agents, each its own process, driven like an operator would:

    0 s    start; the keeper puts "stop" in force
    ~3 s   every agent's sockets are read from /proc, once the test session hears each publish
    T      `phalanx operator translate 0.1 0` (each verb returns once every robot confirmed), as
           soon as the recording (read while it is written) shows the square held and every
           mu-hat converged over the seconds before (what the tests check), at most 25 s
    T+10 s `phalanx operator rotate 10`     (the translation stays: the centroid circles)
    T+20 s `phalanx operator stop`, then `phalanx operator status`
    T+22 s agent 4 is stopped and started again (a restart must get the command in force); the run
           ends once the test session has heard it report that command five times

A test process session (the status role: it may only listen) audits every sample with the
session id its publisher stamped in ``source_info``. The tests then judge the recording, the
audit, the agents' logs and their sockets.

The run keeps the paper's floor friction (1.5 cm/s dead-zone); the agents' friction
compensation (phalanx/agents/actuation.py) is what lets the estimators converge through it.
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from phalanx import roles
from phalanx.analysis.report import shape_errors
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from phalanx.wire.codec import any_decoder
from tests.runtime.helpers import estimates_against_truth, free_port, wait_for_recording, wait_until

pytestmark = pytest.mark.multiprocess

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
OVERRIDES: list[str] = []
TRANSLATE_AT, ROTATE_AT, STOP_AT, RESTART_AT = 25.0, 35.0, 45.0, 47.0
START_BOUND_S = 60.0
"""Bound on the waits for the agents to publish and for the restarted one to report (seconds on
an idle machine)."""
WAIT_MARGIN = 0.7
"""The wait for the square to hold asks for this fraction of each bound the tests then check."""
V, OMEGA_DEG = 0.1, 10.0


# ---------------------------------------------------------------- /proc: an agent's sockets


def socket_inodes(pid: int) -> set[int]:
    """Inodes of every socket the process holds open (from /proc/<pid>/fd)."""
    out = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = fd.readlink()
        except OSError:
            continue
        m = re.match(r"socket:\[(\d+)\]", str(target))
        if m:
            out.add(int(m.group(1)))
    return out


def _hex_addr(text: str) -> tuple[str, int]:
    host, port = text.split(":")
    if len(host) == 8:
        ip = ".".join(str(int(host[i : i + 2], 16)) for i in (6, 4, 2, 0))
    else:
        ip = host
    return ip, int(port, 16)


def net_table(pid: int, name: str) -> dict[int, dict]:
    """``/proc/<pid>/net/<name>`` (tcp, tcp6, udp, udp6, raw) keyed by inode."""
    rows = {}
    path = Path(f"/proc/{pid}/net/{name}")
    if not path.exists():
        return rows
    for line in path.read_text().splitlines()[1:]:
        parts = line.split()
        if len(parts) < 10:
            continue
        rows[int(parts[9])] = {"local": _hex_addr(parts[1]), "remote": _hex_addr(parts[2]), "state": parts[3]}
    return rows


@dataclass
class SocketReport:
    tcp: list[dict]
    udp: list[dict]
    raw: list[dict]
    other: int  # unix or netlink sockets (no network traffic)


def sockets_of(pid: int) -> SocketReport:
    inodes = socket_inodes(pid)
    tcp = {**net_table(pid, "tcp"), **net_table(pid, "tcp6")}
    udp = {**net_table(pid, "udp"), **net_table(pid, "udp6")}
    raw = {**net_table(pid, "raw"), **net_table(pid, "raw6")}
    mine = lambda table: [table[i] for i in inodes if i in table]  # noqa: E731
    t, u, r = mine(tcp), mine(udp), mine(raw)
    return SocketReport(tcp=t, udp=u, raw=r, other=len(inodes) - len(t) - len(u) - len(r))


# ---------------------------------------------------------------- the run


@dataclass
class Audit:
    """Every sample the test process saw: (receipt time, key, source zid, payload)."""

    samples: list[tuple[float, str, str | None, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample) -> None:
        si = sample.source_info
        zid = None if si is None else str(si.source_id.zid)
        with self.lock:
            self.samples.append((time.monotonic(), str(sample.key_expr), zid, sample.payload.to_bytes()))

    def of(self, key: str):
        with self.lock:
            return [s for s in self.samples if s[1] == key]


@dataclass
class RunResult:
    fleet: object
    audit: Audit
    sockets: dict[int, SocketReport]
    times: dict[str, float]  # wall time.time() of each operator step
    outputs: dict[str, str]
    restart: dict
    recording: object
    zids: dict[int, list[str]]


def operator_cli(fleet, *args: str, timeout: float = 20.0) -> str:
    from phalanx.runtime.launcher import COMMAND

    argv = [*COMMAND, *fleet.operator_cli_prefix()[1:], *args]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr
    return done.stdout


def agent_zids(fleet, robot: int) -> list[str]:
    text = (fleet.logs / f"agent-{robot}.log").read_text()
    return re.findall(rf"agent {robot} started .*? zid=([0-9a-f]+)", text)


def sleep_until(t0: float, t: float) -> None:
    delay = t0 + t - time.monotonic()
    if delay > 0:
        time.sleep(delay)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> RunResult:
    from phalanx.recording import read_recording
    from phalanx.runtime.launcher import Fleet

    tmp = tmp_path_factory.mktemp("fleet")
    fleet = Fleet(SCENARIO, OVERRIDES, port=free_port(), run_dir=tmp / "run", include_scans=True, play_script=False)
    audit = Audit()
    times: dict[str, float] = {}
    outputs: dict[str, str] = {}
    sockets: dict[int, SocketReport] = {}
    restart: dict = {}
    try:
        fleet.start()
        with runtime_session.open_client(fleet.creds("status"), connect_timeout_ms=5000) as session:
            subs = [session.declare_subscriber(k, audit) for k in roles.STATUS.read_exprs(fleet.scenario.fleet)]
            # every agent heard publishing: its sockets are open, and read from /proc
            tel_keys = [keys.telemetry(fleet.scenario.fleet, r) for r in fleet.robots]
            assert wait_until(lambda: all(audit.of(k) for k in tel_keys), START_BOUND_S, 0.1), (
                "an agent never published"
            )
            for r in fleet.robots:
                sockets[r] = sockets_of(fleet.children[f"agent-{r}"].pid)
            # each verb returns once every robot has confirmed the command: time it from there
            scn = fleet.scenario
            wait_for_recording(
                fleet.record, lambda rec: not holding_problems(rec, scn, time.time(), WAIT_MARGIN), TRANSLATE_AT
            )
            t0 = time.monotonic() - TRANSLATE_AT  # the schedule from here on runs from the translate
            times["translate_start"] = time.time()  # the end of the static part
            outputs["translate"] = operator_cli(fleet, "translate", str(V), "0")
            times["translate"] = time.time()
            sleep_until(t0, ROTATE_AT)
            times["rotate_start"] = time.time()
            outputs["rotate"] = operator_cli(fleet, "rotate", str(OMEGA_DEG))
            times["rotate"] = time.time()
            sleep_until(t0, STOP_AT)
            times["stop_start"] = time.time()
            outputs["stop"] = operator_cli(fleet, "stop")
            times["stop"] = time.time()
            outputs["status"] = operator_cli(fleet, "status")
            sleep_until(t0, RESTART_AT)
            restart["at"] = time.monotonic()
            child = fleet.restart("agent-4")
            restart["pid"] = child.pid
            # the restarted agent heard reporting the command in force, then a few ticks more
            back = lambda: restarted_ticks_in_force(audit, fleet.scenario.fleet, restart["at"]) >= 5  # noqa: E731
            assert wait_until(back, START_BOUND_S, 0.25), "the restarted agent never reported the command in force"
            for s in subs:
                s.undeclare()
        fleet.check()
    finally:
        fleet.stop()
    rec = read_recording(fleet.record)
    zids = {r: agent_zids(fleet, r) for r in fleet.robots}
    return RunResult(fleet, audit, sockets, times, outputs, restart, rec, zids)


# ---------------------------------------------------------------- helpers over the recording


def window(rec, t_from: float, t_to: float) -> np.ndarray:
    """Truth sample indices with log time (wall [s]) in [t_from, t_to]."""
    t = rec.truth.log_time_ns / 1e9
    return np.flatnonzero((t >= t_from) & (t <= t_to))


def fit_frame(positions: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """The orthogonal map Q (rotation or reflection) with positions - centroid ~ Q shape."""
    pc = positions - positions.mean(axis=0)
    u, _, vt = np.linalg.svd(shape.T @ pc)
    return (u @ vt).T


def holding_problems(rec, scenario, t: float, margin: float = 1.0) -> list[str]:
    """Why the square is not yet seen holding, with every mu-hat converged, just before wall time
    ``t``: the checks of the first two recording tests below (8 s and 3 s before ``t``), each
    bound times ``margin`` (the wait asks for a margin: the recording it reads lags the fleet by
    up to a second, which the tests then judge)."""
    idx = window(rec, t - 8.0, t)
    if len(idx) <= 100:
        return [f"{len(idx)} truth samples in the last 8 s"]
    problems = []
    err = np.abs(shape_errors(rec)[idx])
    if not err.max() < 0.02 * margin:
        problems.append(f"edge errors up to {err.max() * 1e3:.1f} mm")
    c = rec.truth.centroids[idx]
    if not (np.linalg.norm(c[-1] - c[0]) < 0.01 * margin and rec.truth.speeds[idx].mean() < 0.01 * margin):
        problems.append("the square moves")
    for me, other, mu_hat, mu_true in estimates_against_truth(rec, scenario, t - 3.0, t):
        if not abs(mu_hat - mu_true) < 0.003 * margin:
            problems.append(f"robot {me} edge {me}-{other}: mu_hat {mu_hat * 1e3:.1f} mm")
    return problems


# ---------------------------------------------------------------- the tests


def test_every_process_stayed_up_and_stopped_cleanly(run):
    assert not run.fleet.died, [c.name for c in run.fleet.died]
    assert not run.fleet.unclean(), run.fleet.stop_lines()
    assert run.recording.complete


def test_square_settles_and_holds(run):
    rec = run.recording
    t_end_static = run.times["translate_start"]
    idx = window(rec, t_end_static - 8.0, t_end_static)
    assert len(idx) > 100
    err = np.abs(shape_errors(rec)[idx])
    assert err.max() < 0.02, f"edge errors up to {err.max() * 1e3:.1f} mm while holding"
    c = rec.truth.centroids[idx]
    assert np.linalg.norm(c[-1] - c[0]) < 0.01, "the square drifted while holding"
    assert rec.truth.speeds[idx].mean() < 0.01


def test_mu_hats_converge_to_the_true_discrepancies(run):
    rec, scn = run.recording, run.fleet.scenario
    t_end = run.times["translate_start"]
    estimates = estimates_against_truth(rec, scn, t_end - 3.0, t_end)
    for me, other, mu_hat, mu_true in estimates:
        assert abs(mu_hat - mu_true) < 0.003, (
            f"robot {me} edge {me}-{other}: mu_hat {mu_hat * 1e3:.1f} mm, true {mu_true * 1e3:.1f} mm"
        )
    assert len(estimates) == len(scn.edges)


def test_agent_clocks_disagree_by_hours_and_run_at_their_own_rates(run):
    rec, scn = run.recording, run.fleet.scenario
    offsets, slopes = {}, {}
    for r in scn.robots:
        tel = rec.telemetry[r.id]
        wall = tel.log_time_ns / 1e9
        first = wall < run.times["stop"]  # before agent 4 restarts (and with it its clock)
        slope, intercept = np.polyfit(wall[first] - wall[0], tel.stamp[first], 1)
        slopes[r.id] = slope
        offsets[r.id] = intercept
        assert slope == pytest.approx(1.0 + r.clock_skew, abs=0.004), f"robot {r.id}"
        # ticks are jittery on the robot's own clock: periods scatter around 1 / rate
        periods = np.diff(tel.stamp[first])
        assert periods.std() > 0.002
    spread = max(offsets.values()) - min(offsets.values())
    assert spread > 3600, f"agent clocks only {spread:.0f} s apart"
    assert max(slopes.values()) - min(slopes.values()) > 0.01  # skews a few percent apart


def test_operator_translate_then_rotate_moves_the_formation_as_commanded(run):
    rec, scn = run.recording, run.fleet.scenario
    shape = scn.shape_positions()
    shape = shape - shape.mean(axis=0)
    # translation: centroid velocity = Q (V, 0), Q the fitted frame of the formation
    idx = window(rec, run.times["translate"] + 3.0, run.times["rotate_start"])
    t = rec.truth.log_time_ns[idx] / 1e9
    c = rec.truth.centroids[idx]
    vel = np.array([np.polyfit(t, c[:, k], 1)[0] for k in range(2)])
    q = fit_frame(rec.truth.positions[idx[len(idx) // 2]], shape)
    expected = q @ np.array([V, 0.0])
    assert np.linalg.norm(vel - expected) < 0.02, f"centroid velocity {vel}, commanded {expected}"
    # rotation (translation kept): formation turns at OMEGA (sign flips for a mirrored formation)
    idx = window(rec, run.times["rotate"] + 3.0, run.times["stop_start"])
    t = rec.truth.log_time_ns[idx] / 1e9
    thetas = []
    for k in idx:
        qk = fit_frame(rec.truth.positions[k], shape)
        thetas.append(np.arctan2(qk[1, 0], qk[0, 0]))
    omega = np.polyfit(t, np.unwrap(thetas), 1)[0]
    det = np.linalg.det(q)
    assert omega * det == pytest.approx(np.radians(OMEGA_DEG), rel=0.25)
    speed = np.linalg.norm(np.diff(rec.truth.centroids[idx], axis=0), axis=1).sum() / (t[-1] - t[0])
    assert speed == pytest.approx(V, rel=0.25)
    # after stop the formation stands still again: its centroid stays within 1 cm, and what the
    # robots still do is finish the shape the motion bent (friction-compensation pulses of a few
    # mm; on a loaded machine late ticks bend it more, and finishing takes a second longer), at
    # under a tenth of the commanded speed. Judge where it goes, not the instantaneous speed.
    idx = window(rec, run.times["stop"] + 2.0, run.times["stop"] + 2.0 + 0.5 * (RESTART_AT - STOP_AT))
    c = rec.truth.centroids[idx]
    assert np.linalg.norm(c[-1] - c[0]) < 0.01
    assert np.median(rec.truth.speeds[idx]) < 0.1 * V


def test_operator_status_prints_the_command_in_force(run):
    out = run.outputs["status"]
    assert "label='stop'" in out
    assert "in force: vx=0 m/s vy=0 m/s omega=0 deg/s" in out
    assert "sent seq=" in run.outputs["rotate"] and "omega=10 deg/s" in run.outputs["rotate"]
    assert "vx=0.1 m/s" in run.outputs["rotate"]  # rotate kept the translation


def restarted_ticks_in_force(audit: Audit, fleet: str, since: float) -> int:
    """Agent 4's telemetry samples received after ``since`` [s; monotonic] that report the last
    command the keeper sent it (the test below finds the restarted process's first one)."""
    decoder = any_decoder(fleet)
    ops = [decoder.decode(k, p) for _, k, _, p in audit.of(keys.op(fleet, 4))]
    if not ops:
        return 0
    in_force = max(c.seq for c in ops if c is not None)
    rows = [decoder.decode(k, p) for t, k, _, p in audit.of(keys.telemetry(fleet, 4)) if t > since]
    return sum(1 for tel in rows if tel is not None and tel.operator_seq == in_force)


def restarted_rows(run, key: str, decoder) -> list:
    """Agent 4's telemetry from its second process: (receipt time, Telemetry) rows.

    Both processes log in with the one session id of agent 4's credentials (one session per
    identity), so the zid does not tell them apart: the new process counts its telemetry seq
    from 0 again, the first drop of seq after the restart began is where it starts.
    """
    zid = run.zids[4][-1]
    rows = [(t, decoder.decode(k, p)) for t, k, z, p in run.audit.of(key) if z == zid]
    for i in range(1, len(rows)):
        if rows[i][0] > run.restart["at"] and rows[i][1].seq < rows[i - 1][1].seq:
            return rows[i:]
    return []


def test_a_restarted_agent_gets_the_command_in_force_within_a_second(run):
    fleet = run.fleet
    key = keys.telemetry(fleet.scenario.fleet, 4)
    decoder = any_decoder(fleet.scenario.fleet)
    rows = restarted_rows(run, key, decoder)
    assert rows, "no telemetry from the restarted agent"
    stop_seq = max(
        c.seq
        for _, k, _, p in run.audit.samples
        if k == keys.op(fleet.scenario.fleet, 4)
        for c in [decoder.decode(k, p)]
    )
    first = rows[0][0]
    got = [t for t, tel in rows if tel.operator_seq == stop_seq]
    assert got, "the restarted agent never got the command in force"
    assert got[0] - first <= 1.0 + 0.25, f"took {got[0] - first:.2f} s (plus one tick)"


def test_audit_every_cmd_and_telemetry_sample_comes_from_its_own_agent(run):
    fleet = run.fleet
    all_zids = {z: r for r, zs in run.zids.items() for z in zs}
    # agent 4 started twice (restarted), both times with its credentials' one session id
    assert len(run.zids[4]) == 2 and run.zids[4][0] == run.zids[4][1], run.zids[4]
    assert len(all_zids) == len(fleet.robots)
    counted = 0
    for _, key, zid, _ in run.audit.samples:
        _, kind, robot = keys.parse(key)
        if kind in ("cmd", "telemetry"):
            assert zid is not None, f"{key} without source info"
            assert all_zids.get(zid) == robot, f"{key} published by session {zid} (agent {all_zids.get(zid)})"
            counted += 1
        else:
            assert zid not in all_zids, f"an agent published on {key}"
    assert counted > 4 * 2 * 5 * 30


def test_every_agent_received_only_its_own_keys(run):
    rec = run.recording
    for r in run.fleet.robots:
        tel = rec.telemetry[r]
        assert set(tel.received) == {f"scan/{r}", f"op/{r}"}, f"robot {r} received {sorted(tel.received)}"
        assert tel.received[f"scan/{r}"].max() > 10  # max: a restarted agent counts again from 0


def test_each_agent_has_one_tcp_connection_to_the_router_and_nothing_else(run):
    port = run.fleet.port
    for r, rep in run.sockets.items():
        assert len(rep.tcp) == 1, f"agent {r} tcp sockets: {rep.tcp}"
        conn = rep.tcp[0]
        assert conn["state"] == "01", f"agent {r}: not an established connection: {conn}"  # ESTABLISHED
        assert conn["remote"] == ("127.0.0.1", port), f"agent {r} connected to {conn['remote']}"
        assert not rep.udp, f"agent {r} has UDP sockets: {rep.udp}"
        assert not rep.raw, f"agent {r} has raw sockets"
