"""The router under an idle-connection flood, failed logins, and duplicate logins.

Finding (issue 7): 150 idle TCP connections to the router, topped up, made every new login
fail for 30 s (Zenoh's default handshake: 100 pending connections, 10 s each). The router's
handshake limits (phalanx/runtime/session.py) make a login under that flood go through at once;
benchmarks/bench_router_flood.py measures both configurations.
"""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh

from phalanx.runtime import logins
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import CONDITION_BOUND_S, ROUTER_START_TIMEOUT_S, Process, wait_until

FLOOD = 150
FLOOD_S = 14.0


def start_router(run, log_path: Path, *extra: str) -> Process:
    proc = Process([sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path), *extra], log_path)
    if not proc.wait_for_log("router listening on", ROUTER_START_TIMEOUT_S):
        proc.stop()
        pytest.fail(f"router did not start:\n{proc.log_text()}")
    return proc


# ------------------------------------------------------------------------------ config


def test_router_config_tunes_the_handshake_against_floods(run_dir):
    conf = runtime_session.router_config(run_dir)
    unicast = conf["transport"]["unicast"]
    n = len(run_dir.robots)
    assert unicast["accept_timeout"] == runtime_session.accept_timeout_ms(n) < 10000  # Zenoh's default: 10 s
    assert unicast["accept_pending"] == runtime_session.ACCEPT_PENDING > 1024  # default 100; > one host's fd limit
    assert unicast["max_links"] == 1
    z = zenoh.Config.from_json5(runtime_session.router_config_json5(run_dir))
    assert json.loads(z.get_json("transport/unicast/accept_pending")) == runtime_session.ACCEPT_PENDING
    assert json.loads(z.get_json("transport/link/tx/lease")) == runtime_session.ROUTER_LEASE_MS


def test_the_session_cap_and_the_timeouts_grow_with_the_fleet(tmp_path):
    """At 256 robots the old fixed cap (256) was below the fleet's own processes; the cap now
    holds every process of the run twice (a restarted one's old session lingers for a lease)."""
    from phalanx.runtime.plan import build_plan, run_agent_config
    from phalanx.runtime.supervisor import fleet_size_overrides
    from phalanx.scenario.examples import find_scenario

    for n in (4, 64, 256):
        run = runtime_session.create_run_dir("paper", list(range(1, n + 1)), path=tmp_path / f"run{n}")
        unicast = runtime_session.router_config(run)["transport"]["unicast"]
        overrides, scn = fleet_size_overrides(find_scenario(None), [], n)
        plan = build_plan(scn, "paper", overrides, target="local", run_dir=run.path, port=7447, record=run.path / "r")
        clients = [p for p in plan.processes if p.role != "router"]
        assert len(clients) >= n
        assert unicast["max_sessions"] >= 2 * (len(clients) + 2) and unicast["max_sessions"] >= 256
        assert unicast["accept_timeout"] == runtime_session.ACCEPT_TIMEOUT_MS + 20 * n
        assert run_agent_config(scn, 1).connect_timeout_s == (runtime_session.CONNECT_TIMEOUT_MS + 200 * n) / 1e3
    assert runtime_session.max_sessions(256) == 2 * (256 + len(runtime_session.FIXED_USERS)) + 64
    assert runtime_session.max_sessions(4) == 256


def test_every_user_may_declare_only_its_own_liveliness_token():
    acl = runtime_session.acl_rules("paper", [1, 2])
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        tokens = [
            rules[r]
            for r in policy["rules"]
            if "liveliness_token" in rules[r]["messages"] and "ingress" in rules[r]["flows"]
        ]
        assert [(t["flows"], t["key_exprs"]) for t in tokens] == [(["ingress"], [keys.alive("paper", policy["id"])])]


# ------------------------------------------------------------------------------ failed-login watch (no router)


class _Info:
    def __init__(self):
        self.callback = None

    def declare_link_events_listener(self, callback, history=False):
        self.callback = callback
        return SimpleNamespace(undeclare=lambda: None)


def _tcp_line(local: tuple[str, int], remote: tuple[str, int], state: str) -> str:
    def hexep(ep):
        a = bytes(int(x) for x in ep[0].split("."))[::-1].hex().upper()
        return f"{a}:{ep[1]:04X}"

    return f"   0: {hexep(local)} {hexep(remote)} {state} 00000000:00000000 00:00000000 00000000 0 0 123 1"


def _write_tcp(proc_net: Path, rows: list[str]) -> None:
    header = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
    (proc_net / "tcp").write_text(header + "\n".join(rows) + "\n")


def test_failed_login_watch_tells_sessions_from_failed_and_stalled_logins(tmp_path, caplog):
    info = _Info()
    router = ("127.0.0.1", 7447)
    _write_tcp(
        tmp_path, [_tcp_line(router, ("0.0.0.0", 0), "0A"), _tcp_line(router, ("127.0.0.1", 40000), "06")]
    )  # TIME_WAIT from before the router
    watch = logins.FailedLoginWatch(
        SimpleNamespace(info=info),
        {7447},
        accept_timeout_s=2.0,
        interval_s=3600,
        summary_every_s=10.0,
        proc_net=tmp_path,
    )
    try:
        good, bad, idle = ("127.0.0.1", 40001), ("127.0.0.1", 40002), ("127.0.0.1", 40003)
        _write_tcp(
            tmp_path,
            [
                _tcp_line(router, ("0.0.0.0", 0), "0A"),
                _tcp_line(router, ("127.0.0.1", 40000), "06"),
                _tcp_line(router, good, "01"),
                _tcp_line(router, bad, "06"),
                _tcp_line(router, idle, "01"),
            ],
        )
        watch.poll(now=100.0)
        info.callback(
            SimpleNamespace(
                kind=zenoh.SampleKind.PUT,  # the good one logged in
                link=SimpleNamespace(dst="tcp/127.0.0.1:40001"),
            )
        )
        assert watch.pending() == 2 and watch.failed == 0
        watch.poll(now=100.6)
        assert watch.failed == 1  # the closed one, at once
        watch.poll(now=102.6)
        assert watch.failed == 2 and watch.pending() == 0  # the idle one, after the accept timeout
        _write_tcp(tmp_path, [_tcp_line(router, ("0.0.0.0", 0), "0A")])
        watch.poll(now=103.0)  # all gone: nothing counted twice, the session not at all
        assert watch.failed == 2
        with caplog.at_level("WARNING", logger="phalanx.router"):
            watch.poll(now=111.0)
        assert "router logins failed: 2 in the last 11 s, from 127.0.0.1 (2)" in caplog.text
    finally:
        watch.close()


def test_a_session_hours_old_is_not_a_failed_login(tmp_path):
    info = _Info()
    router, client = ("127.0.0.1", 7447), ("127.0.0.1", 40001)
    _write_tcp(tmp_path, [_tcp_line(router, ("0.0.0.0", 0), "0A")])
    watch = logins.FailedLoginWatch(
        SimpleNamespace(info=info), {7447}, accept_timeout_s=2.0, interval_s=3600, proc_net=tmp_path
    )
    try:
        _write_tcp(tmp_path, [_tcp_line(router, client, "01")])
        info.callback(SimpleNamespace(kind=zenoh.SampleKind.PUT, link=SimpleNamespace(dst="tcp/127.0.0.1:40001")))
        for hours in (0, 1, 5):
            watch.poll(now=time.monotonic() + 3600 * hours)
        assert watch.failed == 0 and watch.pending() == 0
    finally:
        watch.close()


def test_tcp_table_addresses_decode(tmp_path):
    assert logins._hex_endpoint("0100007F:1D17") == ("127.0.0.1", 7447)
    assert logins._hex_endpoint("0000000000000000FFFF00000100007F:1D17") == ("127.0.0.1", 7447)
    assert logins._locator_endpoint("tcp/[::ffff:10.77.1.2]:5000") == ("10.77.1.2", 5000)
    assert logins._locator_endpoint("tcp/127.0.0.1:5000") == ("127.0.0.1", 5000)


# ------------------------------------------------------------------------------ against a real router


def _login_seconds(run, user: str, timeout_ms: int) -> float:
    t0 = time.monotonic()
    with runtime_session.open_client(run.credentials_file(user), connect_timeout_ms=timeout_ms):
        return time.monotonic() - t0


@pytest.mark.multiprocess
def test_logins_go_through_a_topped_up_flood_of_idle_connections(run_dir, tmp_path):
    router = start_router(run_dir, tmp_path / "router.log")
    host, port = run_dir.endpoint.split("/")[1].rsplit(":", 1)
    flood = Process(
        [sys.executable, "-m", "tests.runtime.flood", host, port, str(FLOOD), str(FLOOD_S)], tmp_path / "flood.log"
    )
    try:
        assert flood.wait_for_log("flood ready", 20.0), flood.log_text()
        time.sleep(2 * runtime_session.ACCEPT_TIMEOUT_MS / 1000)  # the router has closed and the flood replaced some
        # Zenoh's defaults refused every one of these for the whole flood (bench_router_flood.py)
        took = [_login_seconds(run_dir, "agent-1", 5000) for _ in range(3)]
        assert len(took) == 3
        assert flood.popen.wait(FLOOD_S + 20) == 0
    finally:
        flood.stop()
        router.stop()
    m = re.search(r"flood done opened=(\d+) closed_by_router=(\d+)", flood.log_text())
    assert m and int(m.group(2)) >= FLOOD, flood.log_text()  # the router closed the idle ones, the flood topped up
    text = router.log_text()
    # logged, at a limited rate: one line for the new source, then one summary per 10 s
    assert len(re.findall(r"router login failed from 127\.0\.0\.1:\d+", text)) == 1, text
    summaries = re.findall(r"router logins failed: (\d+) in the last", text)
    assert 1 <= len(summaries) <= FLOOD_S / 10 + 3, text
    assert sum(int(n) for n in summaries) >= FLOOD, text


@pytest.mark.multiprocess
def test_wrong_password_is_logged_as_a_failed_login(run_dir, tmp_path):
    router = start_router(run_dir, tmp_path / "router.log")
    try:
        data = runtime_session.client_config_dict(run_dir.credentials("agent-2"))
        data["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
        # the watch polls the TCP table (every 0.25 s): a rejected handshake whose connection
        # opens and closes between two polls leaves nothing to see, so try up to three times
        for _ in range(3):
            with pytest.raises(zenoh.ZError):
                zenoh.open(zenoh.Config.from_json5(json.dumps(data)))
            if router.wait_for_log("router login failed from 127.0.0.1", 5.0):
                break
        assert "router login failed from 127.0.0.1" in router.log_text(), router.log_text()
    finally:
        router.stop()
    assert "router login user=agent-2" not in router.log_text()


@pytest.mark.multiprocess
def test_a_second_session_of_a_single_session_user_is_visible_in_the_census(run_dir, tmp_path):
    # the view is not bound to a session id (the world, the keeper, the recorder and the agents
    # are, and a second session of theirs is refused: tests/runtime/test_one_session.py), so it
    # can log in twice
    router = start_router(run_dir, tmp_path / "router.log")
    try:
        with (
            runtime_session.open_client(run_dir.credentials_file("status")) as watcher_session,
            runtime_session.open_client(run_dir.credentials_file("view")) as first,
        ):
            zid1 = str(first.info.zid())
            assert router.wait_for_log(f"router login user=view session={zid1} sessions=1", CONDITION_BOUND_S), (
                router.log_text()
            )
            # the same census runs in any session allowed to follow the tokens (up's status role)
            census = logins.SessionCensus(watcher_session, run_dir.fleet)
            with runtime_session.open_client(run_dir.credentials_file("view")) as second:
                zid2 = str(second.info.zid())
                assert router.wait_for_log("router duplicate login user=view sessions=2", CONDITION_BOUND_S), (
                    router.log_text()
                )
                assert wait_until(lambda: census.duplicates() == {"view": sorted([zid1, zid2])}, CONDITION_BOUND_S), (
                    census.sessions()
                )
                assert census.sessions()["status"] == [str(watcher_session.info.zid())]
            assert router.wait_for_log(f"router logout user=view session={zid2} sessions=1", CONDITION_BOUND_S)
            census.close()
    finally:
        router.stop()
    text = router.log_text()
    assert f"({', '.join(sorted([zid1, zid2]))}): two processes hold view's credentials" in text
    assert "router duplicate login user=status" not in text
