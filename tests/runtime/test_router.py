"""Run directories, the generated router/client configs, and the router process."""

from __future__ import annotations

import json
import signal
import stat
import subprocess
import sys

import pytest
import zenoh

from phalanx.errors import InputError
from phalanx.runtime import router as runtime_router
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import REPO, child_env, free_port, spawn


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_run_dir_has_private_per_user_credentials(run_dir):
    assert _mode(run_dir.path) == 0o700
    assert run_dir.users == [
        "world",
        "operator",
        "recorder",
        "view",
        "monitor",
        "replay",
        "agent-1",
        "agent-2",
        "agent-3",
    ]
    lines = run_dir.dictionary_file.read_text().splitlines()
    assert _mode(run_dir.dictionary_file) == 0o600
    assert not any(line.startswith("#") or not line.strip() for line in lines)
    table = dict(line.split(":", 1) for line in lines)
    assert list(table) == run_dir.users
    assert len(set(table.values())) == len(table)  # every user its own password
    for user in run_dir.users:
        path = run_dir.credentials_file(user)
        assert _mode(path) == 0o600
        creds = runtime_session.load_credentials(path)
        assert (creds.user, creds.password, creds.fleet, creds.endpoint) == (
            user,
            table[user],
            run_dir.fleet,
            run_dir.endpoint,
        )
        assert len(creds.password) >= 24 and ":" not in creds.password
        assert creds.password not in repr(creds)
    # run.json carries no secret
    assert not any(pw in (run_dir.path / runtime_session.RUN_FILE).read_text() for pw in table.values())


def test_load_run_dir_round_trips(run_dir):
    assert runtime_session.load_run_dir(run_dir.path) == run_dir
    assert runtime_session.load_run_dir(str(run_dir.path)).password("agent-2") == run_dir.password("agent-2")


def test_bad_inputs_name_the_fix(tmp_path, run_dir):
    with pytest.raises(InputError, match="not a run directory"):
        runtime_session.load_run_dir(tmp_path)
    with pytest.raises(InputError, match="not part of this run"):
        run_dir.credentials_file("agent-9")
    with pytest.raises(InputError, match="duplicates"):
        runtime_session.create_run_dir("f", [1, 1], base=tmp_path)
    with pytest.raises(InputError, match="not a Zenoh locator"):
        runtime_session.create_run_dir("f", [1], "127.0.0.1:7447", base=tmp_path)
    with pytest.raises(InputError, match="not empty"):
        runtime_session.create_run_dir("f", [1], path=run_dir.path)
    with pytest.raises(InputError, match="belongs to"):
        runtime_session.client_config(run_dir, "agent-1", run_dir.credentials_file("agent-2"))


def test_acl_is_default_deny_with_one_policy_per_user():
    acl = runtime_session.acl_rules("paper", [1, 2, 3, 4])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert len(rules) == len(acl["rules"])
    assert all(r["permission"] == "allow" for r in rules.values())
    assert (
        {p["id"] for p in acl["policies"]}
        == {s["id"] for s in acl["subjects"]}
        == set(runtime_session.users([1, 2, 3, 4]))
    )
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(rules)
    agent = [rules[r] for p in acl["policies"] if p["id"] == "agent-3" for r in p["rules"]]
    allowed = {(flow, m, k) for r in agent for flow in r["flows"] for m in r["messages"] for k in r["key_exprs"]}
    assert allowed == {
        ("ingress", "declare_subscriber", keys.scan("paper", 3)),
        ("ingress", "declare_subscriber", keys.op("paper", 3)),
        ("egress", "put", keys.scan("paper", 3)),
        ("egress", "put", keys.op("paper", 3)),
        ("ingress", "put", keys.cmd("paper", 3)),
        ("ingress", "put", keys.telemetry("paper", 3)),
        ("egress", "declare_subscriber", keys.cmd("paper", "*")),
        ("egress", "declare_subscriber", keys.telemetry("paper", "*")),
        ("ingress", "liveliness_token", keys.alive("paper", "agent-3")),
    }
    recorder = [rules[r] for p in acl["policies"] if p["id"] == "recorder" for r in p["rules"]]
    assert not any("put" in r["messages"] and "ingress" in r["flows"] for r in recorder)


def test_router_config_is_json_without_multicast_and_loads_into_zenoh(run_dir):
    conf = runtime_session.router_config(run_dir)
    text = runtime_session.router_config_json5(run_dir)
    assert json.loads(text) == conf  # strict JSON is json5
    assert conf["mode"] == "router"
    assert conf["listen"]["endpoints"] == [run_dir.endpoint]
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["scouting"]["gossip"]["enabled"] is False
    assert "224.0.0" not in text and 'multicast": {"enabled": true' not in text.replace(" ", "")
    assert conf["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(run_dir.dictionary_file)
    z = zenoh.Config.from_json5(text)
    assert json.loads(z.get_json("mode")) == "router"
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("access_control/default_permission")) == "deny"
    assert json.loads(z.get_json("timestamping/enabled")) == {"router": False, "peer": False, "client": False}


def test_client_config_is_a_loopback_client_without_scouting(run_dir):
    conf = runtime_session.client_config(run_dir, "agent-2")
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == [run_dir.endpoint]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "agent-2"
    assert json.loads(conf.get_json("transport/link/tx/lease")) == runtime_session.CLIENT_LEASE_MS
    over = runtime_session.client_config_from_credentials(run_dir.credentials_file("world"), "tcp/127.0.0.1:1")
    assert json.loads(over.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]


@pytest.mark.multiprocess
def test_print_config_output_reloads_into_zenoh(run_dir):
    out = subprocess.run(
        [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run_dir.path), "--print-config"],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
        env=child_env(),
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == runtime_session.router_config(run_dir)
    zenoh.Config.from_json5(out.stdout)


def test_router_main_creates_a_run_dir_when_missing(tmp_path, capsys):
    assert runtime_router.router_main(tmp_path / "new", print_config=True, fleet="demo", robots=[1, 2]) == 0
    printed = json.loads(capsys.readouterr().out)
    run = runtime_session.load_run_dir(tmp_path / "new")
    assert (run.fleet, run.robots) == ("demo", [1, 2])
    assert printed == runtime_session.router_config(run)


@pytest.mark.multiprocess
def test_router_logs_listening_and_stops_on_sigterm(router, open_client):
    text = router.log_text()
    fleet, n = router.run_dir.fleet, len(router.run_dir.robots)
    assert f"router listening on {router.endpoint} fleet={fleet} robots={n}" in text
    with open_client("world"):
        pass
    assert router.stop(signal.SIGTERM) == 0
    assert "router stopping (signal SIGTERM)" in router.log_text()
    assert "router stopped" in router.log_text()


@pytest.mark.multiprocess
def test_second_router_on_a_busy_port_fails_clearly(router, tmp_path):
    proc = spawn("router", "--run-dir", str(router.run_dir.path), log_path=tmp_path / "second.log")
    try:
        proc.popen.wait(20)
    finally:
        code = proc.stop()
    assert code == 2, proc.log_text()
    assert "router could not listen on" in proc.log_text()


@pytest.mark.multiprocess
def test_client_without_router_fails_at_once_or_waits_if_asked(run_dir):
    conf = runtime_session.client_config(run_dir, "world", endpoint=f"tcp/127.0.0.1:{free_port()}")
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    waiting = runtime_session.client_config(
        run_dir, "world", endpoint=f"tcp/127.0.0.1:{free_port()}", connect_timeout_ms=300
    )
    with pytest.raises(zenoh.ZError):
        zenoh.open(waiting)


@pytest.mark.multiprocess
def test_client_reconnects_after_router_restart(run_dir, start_router, open_client):
    from tests.runtime.helpers import Collector

    f = run_dir.fleet
    first = start_router(run_dir)
    world, agent = open_client("world"), open_client("agent-1")
    got = Collector()
    agent.declare_subscriber(keys.scan(f, 1), got)
    first.stop()
    start_router(run_dir)
    deadline_ok = False
    for _ in range(100):  # bounded: ~5 s
        world.put(keys.scan(f, 1), b"x")
        if got.wait_for(1, timeout_s=0.05):
            deadline_ok = True
            break
    assert deadline_ok
