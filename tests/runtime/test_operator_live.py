"""The operator against a live ``phalanx up --agents 5`` (a lattice, not the default square):
every finding of issue 7 about commands, as a user and as an attacker would try it.

One run, bounded in time; the steps, in order:

- ``translate 0.1 0`` in the README's export-only form (no ``--scenario``): learned from the
  fleet, confirmed by all 5 robots, exit 0;
- a 4-robot ``--scenario``: refused (exit 2); an agent's credentials: refused (exit 2);
- ``nan``, ``inf``, ``50 m/s``, ``1e40 deg/s``, ``scale 1e300 --over 0``: refused (exit 2) naming
  the value or the limit, nothing sent (these refusals run side by side, a few at a time);
  ``translate 2 0 --clamp``: taken, cut down, exit 0;
- an op message with ``seq = 2**64 - 1`` forged with the operator's credentials: dropped by every
  agent (counted in telemetry), and the next verb works (no OverflowError);
- teleop: ``drive`` fed keys, then ``x``: the formation is stopped;
- ``translate 0.1 0``, then ``kill -9`` of the keeper: every robot's lease lapses and the
  formation stops within the lease plus a tick (from telemetry);
- the recording's report still builds.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from phalanx.recording import read_recording
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import OperatorCommand
from tests.runtime.helpers import REPO, Process, up_argv, wait_until

pytestmark = pytest.mark.multiprocess

AGENTS = 5
START_BOUND_S = 60.0
LEASE_S = 2.0
TICK_S = 0.2
SLACK_S = 0.6
"""Delivery and scheduling on a loaded 2-core machine, on top of lease + tick."""
REFUSALS_AT_ONCE = 3
"""Operator commands that must be refused, run side by side (each is its own process)."""


def operator(
    run_dir: Path, *args: str, creds: str = "operator", stdin: bytes | None = None, timeout: float = 40.0
) -> subprocess.CompletedProcess:
    env = dict(os.environ, PHALANX_CREDENTIALS=str(run_dir / "credentials" / f"{creds}.json"))
    return subprocess.run(
        [sys.executable, "-m", "phalanx", "operator", *args],
        capture_output=True,
        input=stdin,
        timeout=timeout,
        cwd=run_dir,
        env=env,
    )


def fleet_listed(run_dir: Path) -> bool:
    """Whether ``operator status --json`` lists every robot (the fleet's shape and each robot heard)."""
    res = operator(run_dir, "status", "--json")
    try:
        return res.returncode == 0 and len(json.loads(res.stdout)["robots"]) == AGENTS
    except (ValueError, KeyError):
        return False


def status_once_confirmed(run_dir: Path, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    """``operator status --json`` once every robot shows the command in force as confirmed, or
    the last one taken within ``timeout_s`` (on a loaded machine a robot's telemetry can come
    after the first status has listened)."""
    deadline = time.monotonic() + timeout_s
    while True:
        res = operator(run_dir, "status", "--json")
        try:
            rows = json.loads(res.stdout)["robots"].values()
            if all(row["confirmed"] for row in rows) or time.monotonic() > deadline:
                return res
        except (ValueError, KeyError):
            if time.monotonic() > deadline:
                return res
        time.sleep(0.5)


def out(res: subprocess.CompletedProcess) -> str:
    return res.stdout.decode(errors="replace") + res.stderr.decode(errors="replace")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    run_dir = tmp / "run"
    record = tmp / "run.mcap"
    up = Process(
        up_argv(
            run_dir,
            record,
            "--no-restart",  # the keeper killed here must stay dead: the lease, not a restart, stops the fleet
            "--agents",
            str(AGENTS),
            "--duration",
            "240",
        ),
        tmp / "up.log",
    )
    results: dict[str, object] = {}
    try:
        assert up.wait_for_log(f"alive={AGENTS + 4}/{AGENTS + 4}", START_BOUND_S), up.log_text()[-3000:]
        # every agent ticking and the world's shape heard: the status lists every robot
        assert wait_until(lambda: fleet_listed(run_dir), START_BOUND_S, 0.5), up.log_text()[-3000:]
        results["translate"] = operator(run_dir, "translate", "0.1", "0")
        # the refusals (each must send nothing, so none depends on another): a few at a time
        refusals = {
            "wrong_scenario": (
                "--scenario",
                str(REPO / "examples" / "paper_static_calibrated.toml"),
                "translate",
                "0.1",
                "0",
            ),
            "nan": ("translate", "nan", "0"),
            "inf": ("translate", "inf", "0"),
            "scale_nan": ("scale", "nan"),
            "fast": ("translate", "50", "0"),
            "spin": ("rotate", "1e40"),
            "huge": ("scale", "1e300", "--over", "0"),
        }
        with ThreadPoolExecutor(max_workers=REFUSALS_AT_ONCE) as pool:
            agent_creds = pool.submit(operator, run_dir, "translate", "0.1", "0", creds="agent-1")
            refused = {name: pool.submit(operator, run_dir, *args) for name, args in refusals.items()}
            results["agent_creds"] = agent_creds.result()
            results.update({name: f.result() for name, f in refused.items()})
        results["clamped"] = operator(run_dir, "translate", "2", "0", "--clamp")
        results["forged"] = forge_max_seq(run_dir)
        results["after_forged"] = operator(run_dir, "stop")
        results["status"] = operator(run_dir, "status", "--json")
        results["drive"] = operator(run_dir, "drive", stdin=b"ddd" + b"x")
        results["after_drive"] = status_once_confirmed(run_dir)
        results["before_kill"] = operator(run_dir, "translate", "0.1", "0")
        results["deadman"] = kill_keeper_and_watch(run_dir, up)
        up.popen.send_signal(signal.SIGINT)
        assert wait_until(lambda: up.popen.poll() is not None, 90.0, 0.2), up.log_text()[-3000:]
    finally:
        up.stop()
    results["log"] = up.log_text()
    results["record"] = record
    return results


def forge_max_seq(run_dir: Path) -> str:
    """Put an op message with seq 2**64 - 1 on every robot's key, with the operator's credentials."""
    with runtime_session.open_client(run_dir / "credentials" / "operator.json") as s:
        creds = runtime_session.load_credentials(run_dir / "credentials" / "operator.json")
        for robot in range(1, AGENTS + 1):
            cmd = OperatorCommand(
                robot=robot,
                seq=2**64 - 1,
                neighbors=[],
                sigma_translation=b"",
                sigma_rotation=b"",
                sigma_scaling=b"",
                label="forged",
            )
            s.put(keys.op(creds.fleet, robot), encode(cmd))
        time.sleep(0.5)
    return "sent"


def kill_keeper_and_watch(run_dir: Path, up: Process) -> dict:
    """kill -9 the keeper; the time after which every robot reports its lease lapsed, and the
    largest commanded speed of any robot from then on for 3 s [m/s]."""
    creds = runtime_session.load_credentials(run_dir / "credentials" / "operator.json")
    decoder = decoder_for_kind("telemetry", creds.fleet)
    rows: list[tuple[float, int, str, float]] = []

    def on_sample(sample) -> None:
        msg = decoder.decode(str(sample.key_expr), sample.payload.to_bytes())
        if msg is not None:
            rows.append((time.monotonic(), msg.robot, msg.operator_state, (msg.vx**2 + msg.vy**2) ** 0.5))

    pid = int(re.findall(r"up started name=operator pid=(\d+)", up.log_text())[-1])
    with runtime_session.open_client(run_dir / "credentials" / "operator.json") as s:
        s.declare_subscriber(keys.telemetry(creds.fleet, "*"), on_sample)
        # every robot heard moving under the translate in force (bounded; moments on an idle machine)
        wait_until(lambda: len({r for _, r, state, v in list(rows) if state == "active" and v > 0.05}) == AGENTS, 30.0)
        moving_before = max(v for _, _, _, v in rows)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)

        def watched_after_lapse() -> bool:  # every robot lapsed, then 3 s of its telemetry after that
            first: dict[int, float] = {}
            for t, r, state, _ in list(rows):
                if t > t_kill and state == "lapsed":
                    first.setdefault(r, t)
            return len(first) == AGENTS and max(t for t, *_ in rows) > max(first.values()) + 3.0

        wait_until(watched_after_lapse, LEASE_S + 60.0, 0.1)
    lapsed_at = {}
    for t, robot, state, _ in rows:
        if t > t_kill and state == "lapsed" and robot not in lapsed_at:
            lapsed_at[robot] = t - t_kill
    all_lapsed = max(lapsed_at.values()) if len(lapsed_at) == AGENTS else None
    after = [v for t, _, _, v in rows if all_lapsed is not None and t - t_kill > all_lapsed + TICK_S]
    return {
        "moving_before": moving_before,
        "lapsed_at": lapsed_at,
        "all_lapsed_s": all_lapsed,
        "max_speed_after": max(after) if after else None,
    }


def test_the_readme_form_learns_the_running_fleet_and_every_robot_confirms(live):
    res = live["translate"]
    assert res.returncode == 0, out(res)
    assert re.search(rf"confirmed seq=\d+ by all {AGENTS} robots", out(res)), out(res)


def test_a_scenario_that_does_not_match_the_running_fleet_is_refused(live):
    res = live["wrong_scenario"]
    assert res.returncode == 2, out(res)
    assert "does not match the running fleet" in out(res) and "Traceback" not in out(res)


def test_an_agents_credentials_cannot_command(live):
    res = live["agent_creds"]
    assert res.returncode == 2 and "'agent-1', which may not command" in out(res), out(res)


@pytest.mark.parametrize(
    "name, words",
    [
        ("nan", "not a finite number"),
        ("inf", "not a finite number"),
        ("scale_nan", "not a finite number"),
        ("fast", "limits.max_speed_m_s"),
        ("spin", "limits.max_rotation_deg_s"),
        ("huge", "scale range"),
    ],
)
def test_bad_and_absurd_values_are_refused_in_one_line(live, name, words):
    res = live[name]
    assert res.returncode == 2, out(res)
    err = res.stderr.decode()
    assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "sent seq=" not in res.stdout.decode()


def test_clamp_cuts_a_command_down_to_the_limits(live):
    res = live["clamped"]
    assert res.returncode == 0, out(res)
    assert "vx=0.15 m/s" in out(res) and "(clamped)" in out(res), out(res)


def test_a_forged_max_seq_is_dropped_by_every_agent_and_locks_nothing(live):
    res = live["after_forged"]
    assert res.returncode == 0, out(res)
    assert "OverflowError" not in out(res) and f"by all {AGENTS} robots" in out(res)
    status = json.loads(live["status"].stdout)
    for robot, row in status["robots"].items():
        assert row["confirmed"] and row["refused"].get("schema", 0) >= 1, (robot, row)


def test_quitting_teleop_stops_the_formation(live):
    res = live["drive"]
    assert res.returncode == 0, out(res)
    status = json.loads(live["after_drive"].stdout)
    assert status["in_force"]["label"] == "stop" and status["in_force"]["vx_m_s"] == 0.0, status
    assert all(row["confirmed"] for row in status["robots"].values()), status


def test_killing_the_keeper_stops_the_formation_within_the_lease(live):
    d = live["deadman"]
    print(d)
    assert live["before_kill"].returncode == 0, out(live["before_kill"])
    assert d["moving_before"] > 0.05
    assert d["all_lapsed_s"] is not None, d
    assert LEASE_S - 0.3 < d["all_lapsed_s"] < LEASE_S + TICK_S + SLACK_S, d
    assert d["max_speed_after"] < 0.05, d  # shape keeping only


def test_the_run_still_reports(live):
    log = live["log"]
    assert "up died name=operator rc=-9" in log
    rec = read_recording(live["record"])
    assert sorted(rec.telemetry) == list(range(1, AGENTS + 1))
    assert Path(live["record"]).with_suffix(".report.json").exists(), log[-3000:]
