"""One session per identity at a real router, whatever the client declares.

Red-team finding: a raw Zenoh client with agent-2's credentials and no liveliness token put
``cmd/2`` at 50 Hz for 8 s; robot 2 drove off, the router logged nothing and the census (which
counts only sessions that declare a token) showed no duplicate. The world, the keeper, the
recorder and every agent are now bound to the session id in their credentials file: the ACL
grants their rules to that id only, and Zenoh admits one transport per id.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh

from phalanx.runtime import logins
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import CONDITION_BOUND_S, Collector, free_port, wait_until

FLOOD_HZ = 50.0
EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


def _password_only(run, user: str) -> zenoh.Config:
    """A raw client with ``user``'s name and password and nothing else (no session id, no token)."""
    creds = run.credentials(user)
    stolen = runtime_session.Credentials(creds.user, creds.password, creds.fleet, creds.endpoint)
    return zenoh.Config.from_json5(json.dumps(runtime_session.client_config_dict(stolen)))


BOUND = ["agent-1", "agent-2", "agent-3", "keeper", "recorder", "world"]
"""The users of the ``run_dir`` fixture's three-robot run bound to one session each."""


def test_run_dir_binds_the_world_the_keeper_the_recorder_and_every_agent_to_one_session_id(run_dir):
    ids = run_dir.session_ids()
    assert sorted(ids) == BOUND
    assert len(set(ids.values())) == len(BOUND)
    subjects = {s["id"]: s for s in runtime_session.router_config(run_dir)["access_control"]["subjects"]}
    for user in BOUND:
        assert subjects[user]["zids"] == [ids[user]], user
        assert runtime_session.client_config_dict(run_dir.credentials(user))["id"] == ids[user]
    for shared in ("operator", "status", "view", "monitor"):  # a person's tools, several at once
        assert "zids" not in subjects[shared], shared
        assert run_dir.credentials(shared).session_id is None


def test_the_router_reads_the_session_ids_from_its_own_directory_without_any_credentials_file(tmp_path):
    """A router's container (compose) and the hub of several hosts get run.json and router/
    only: the ACL's session ids must come from there, not from the users' credentials files."""
    import shutil

    run = runtime_session.create_run_dir("test", [1, 2, 3], path=tmp_path / "run", sites={"robots": [2, 3]})
    ids = run.session_ids()
    assert ids == {
        u: run.credentials(u).session_id for u in ("world", "keeper", "recorder", "agent-1", "agent-2", "agent-3")
    }
    shutil.rmtree(run.path / runtime_session.CREDENTIALS_DIR)
    router_only = runtime_session.load_run_dir(run.path)
    assert router_only.session_ids() == ids
    assert router_only.session_ids("robots") == {u: ids[u] for u in ("agent-2", "agent-3")}
    subjects = {s["id"]: s for s in runtime_session.router_config(router_only)["access_control"]["subjects"]}
    assert subjects["agent-2"]["zids"] == [ids["agent-2"]]
    for f in (run.sessions_file, run.site_sessions_file("robots")):
        assert f.stat().st_mode & 0o777 == 0o600


@pytest.mark.multiprocess
def test_a_stolen_agent_password_cannot_move_its_robot_and_the_router_names_the_session(router, tmp_path):
    run = router.run_dir
    fleet = run.fleet
    seen = Collector()
    with (
        runtime_session.open_client(run.credentials_file("world")) as world,
        runtime_session.open_client(run.credentials_file("agent-2")) as agent,
        runtime_session.open_client(run.credentials_file("status")) as watcher,
    ):
        census = logins.SessionCensus(watcher, fleet)  # as `phalanx up`'s status follows the sessions
        world.declare_subscriber(keys.cmd(fleet, "*"), seen)
        # positive control: the real agent's commands reach the world
        assert wait_until(lambda: (agent.put(keys.cmd(fleet, 2), b"real"), seen.count() > 0)[1], CONDITION_BOUND_S)
        real = seen.count()
        with zenoh.open(_password_only(run, "agent-2")) as thief:
            zid = str(thief.info.zid())
            stop = threading.Event()
            sent = 0
            for _ in range(int(2.5 * FLOOD_HZ)):  # 2.5 s of cmd/2 at 50 Hz
                thief.put(keys.cmd(fleet, 2), b"stolen")
                sent += 1
                stop.wait(1.0 / FLOOD_HZ)
            agent.put(keys.cmd(fleet, 2), b"real")  # the real agent still gets through meanwhile
            assert seen.wait_for(real + 1)
            assert sent > 100
            stolen = [p for _, p in seen.samples if p == b"stolen"]
            assert not stolen, f"a session with agent-2's password alone put {len(stolen)} commands for robot 2"
            assert router.process.wait_for_log(f"router unidentified session zid={zid}", CONDITION_BOUND_S), (
                router.log_text()
            )
            # the router announces it, so up's status and verdict name it (runtime/status.py)
            assert wait_until(lambda: census.unidentified() == [zid], CONDITION_BOUND_S), census.sessions()
            assert census.duplicates() == {}
        assert wait_until(lambda: census.unidentified() == [], CONDITION_BOUND_S), (
            "the announcement outlived the session"
        )
        census.close()
    text = router.log_text()
    assert f"router session user=agent-2 zid={run.session_ids()['agent-2']}" in text


@pytest.mark.multiprocess
@pytest.mark.parametrize("user", ["agent-1", "keeper", "recorder", "world"])
def test_a_second_session_with_a_bound_users_whole_file_is_refused_while_the_first_lives(router, user):
    run = router.run_dir
    file = run.credentials_file(user)
    first = runtime_session.open_client(file)
    try:
        assert router.process.wait_for_log(f"router session user={user} zid={run.session_ids()[user]}", 5.0)
        with pytest.raises(zenoh.ZError):  # at its handshake, at once (no connect timeout)
            runtime_session.open_client(file)
    finally:
        first.close()
    # a restarted process (the same file, once the first session is gone) is admitted again
    assert router.process.wait_for_log(f"router session closed user={user}", CONDITION_BOUND_S), router.log_text()
    with runtime_session.open_client(file) as again:
        assert str(again.info.zid()) == run.session_ids()[user]


@pytest.mark.multiprocess
def test_the_keepers_and_the_recorders_passwords_alone_neither_command_nor_read(router):
    """A raw client with the keeper's password (no session id) puts ``op/2``; one with the
    recorder's subscribes to the truth. Neither gets through, and the router names both; the
    real keeper's command and the status's truth (positive controls) do."""
    run = router.run_dir
    fleet = run.fleet
    heard, truth, control = Collector(), Collector(), Collector()
    with (
        runtime_session.open_client(run.credentials_file("agent-2")) as agent,
        runtime_session.open_client(run.credentials_file("keeper")) as keeper,
        runtime_session.open_client(run.credentials_file("world")) as world,
        runtime_session.open_client(run.credentials_file("status")) as status,
        zenoh.open(_password_only(run, "keeper")) as keeper_thief,
        zenoh.open(_password_only(run, "recorder")) as recorder_thief,
    ):
        agent.declare_subscriber(keys.op(fleet, 2), heard)
        recorder_thief.declare_subscriber(keys.truth(fleet), truth)
        status.declare_subscriber(keys.truth(fleet), control)
        for _ in range(20):
            keeper_thief.put(keys.op(fleet, 2), b"stolen")
        assert wait_until(lambda: (keeper.put(keys.op(fleet, 2), b"kept"), heard.count() > 0)[1], 5.0)
        assert [p for _, p in heard.samples if p == b"stolen"] == []
        assert wait_until(lambda: (world.put(keys.truth(fleet), b"t"), control.count() > 0)[1], 5.0)
        seen = control.count()
        world.put(keys.truth(fleet), b"t")  # after the thief's subscription: the status gets it, the thief not
        assert control.wait_for(seen + 1, timeout_s=5.0)
        for thief in (keeper_thief, recorder_thief):
            zid = str(thief.info.zid())
            assert router.process.wait_for_log(f"router unidentified session zid={zid}", 5.0), router.log_text()
        assert truth.count() == 0, "a session with the recorder's password alone read the truth"


def test_up_names_an_unidentified_session_in_its_status_line_and_verdict():
    from phalanx.runtime.status import FleetStatus, verdict
    from phalanx.scenario.load import load_scenario

    snap = {"robots": {}, "true_error_mm": 1.0}
    v = verdict(snap, duplicate_logins=[logins.UNIDENTIFIED, "view"])
    assert not v.healthy
    assert "a session that no identity names logged in" in v.line()
    assert "two sessions logged in as view" in v.line() and "as unidentified" not in v.line()
    assert verdict(snap).healthy
    board = FleetStatus(load_scenario(EXAMPLE))
    line = board.fleet_line(duplicate_logins={logins.UNIDENTIFIED: 1})
    assert "UNIDENTIFIED SESSION (1" in line and "DUPLICATE LOGIN" not in line
    assert "UNIDENTIFIED" not in board.fleet_line()


@pytest.mark.multiprocess
def test_operator_status_names_an_unidentified_session(tmp_path):
    from phalanx.errors import RunError
    from phalanx.runtime.launcher import Fleet
    from phalanx.runtime.operator import OperatorTarget, fleet_status

    fleet = Fleet(EXAMPLE, [], port=free_port(), run_dir=tmp_path / "run", include_scans=False, play_script=False)
    try:
        fleet.start()
        target = OperatorTarget(None, [], Path(fleet.creds("operator")), None, 1.5)

        def status_once_up():
            try:
                return fleet_status(target)
            except RunError:  # the world has not published its shape yet
                return None

        got = []
        assert wait_until(lambda: got.append(status_once_up()) or got[-1] is not None, 60.0), "no fleet to ask"
        clean = got[-1]
        assert clean.unidentified_sessions == [] and clean.duplicate_logins == {}
        with zenoh.open(_password_only(fleet.run, "agent-2")) as thief:
            zid = str(thief.info.zid())
            assert wait_until(lambda: zid in fleet_status(target).unidentified_sessions, 20.0)
            lines = fleet_status(target).lines()
        assert any(line.startswith(f"UNIDENTIFIED SESSION {zid}") for line in lines), lines
    finally:
        fleet.stop()
