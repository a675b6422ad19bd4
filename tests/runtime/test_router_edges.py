"""A fleet over several hosts: edge routers in the run directory, their configs and ACLs.

The linked routers themselves run in network namespaces: tests/runtime/test_multihost*.py.
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import time

import pytest
import zenoh

from phalanx.errors import InputError
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import REPO, child_env

EDGES = {"robots-a": [1, 2, 3], "robots-b": [4]}


@pytest.fixture
def multi(tmp_path):
    return runtime_session.create_run_dir("paper", [1, 2, 3, 4], path=tmp_path / "run", edges=EDGES)


def _flows(acl: dict, policy_id: str) -> set[tuple[str, str, str]]:
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["id"] == policy_id)
    return {
        (f, m, k)
        for r in policy["rules"]
        for f in rules[r]["flows"]
        for m in rules[r]["messages"]
        for k in rules[r]["key_exprs"]
    }


def test_run_dir_has_an_edge_user_and_a_dictionary_of_only_its_agents(multi):
    assert multi.edges == EDGES
    assert multi.users[-2:] == ["router-robots-a", "router-robots-b"]
    assert runtime_session.load_run_dir(multi.path) == multi
    full = dict(line.split(":", 1) for line in multi.dictionary_file.read_text().splitlines())
    assert set(full) == set(multi.users)
    for edge, robots in EDGES.items():
        path = multi.edge_dictionary_file(edge)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        local = dict(line.split(":", 1) for line in path.read_text().splitlines())
        assert local == {f"agent-{r}": full[f"agent-{r}"] for r in robots}  # no world, operator, router password
    assert not any(pw in (multi.path / "run.json").read_text() for pw in full.values())


def test_bad_edges_name_the_fix(tmp_path):
    with pytest.raises(InputError, match="robot 5 is not in the fleet"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, edges={"a": [5]})
    with pytest.raises(InputError, match="behind two edge routers"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, edges={"a": [1], "b": [1, 2]})
    with pytest.raises(InputError, match="edge router name"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, edges={"A b": [1]})
    assert runtime_session.parse_edge("robots-a=1,2,3") == ("robots-a", [1, 2, 3])
    for bad in ("robots-a", "robots-a=", "robots-a=x", "=1"):
        with pytest.raises(InputError):
            runtime_session.parse_edge(bad)


def test_hub_gives_an_edge_router_exactly_its_agents_flows(multi):
    acl = runtime_session.acl_rules(multi.fleet, multi.robots, multi.edges)
    subject = next(s for s in acl["subjects"] if s["id"] == "router-robots-a")
    assert subject == {"id": "router-robots-a", "usernames": ["router-robots-a"]}
    union = set().union(*(_flows(acl, f"agent-{r}") for r in EDGES["robots-a"]))
    assert _flows(acl, "router-robots-a") == union
    assert ("egress", "put", keys.scan("paper", 4)) not in union
    assert _flows(acl, "router-robots-b") == _flows(acl, "agent-4")


def test_edge_router_acl_has_its_agents_and_a_mirrored_uplink(multi):
    conf = runtime_session.router_config(
        multi, edge="robots-a", connect=["tcp/10.77.1.1:7447"], uplink_interfaces=["eth1"], listen="tcp/127.0.0.1:7447"
    )
    assert conf["connect"]["endpoints"] == ["tcp/10.77.1.1:7447"]
    usrpwd = conf["transport"]["auth"]["usrpwd"]
    assert usrpwd["user"] == "router-robots-a"
    assert usrpwd["password"] == multi.password("router-robots-a")
    assert usrpwd["dictionary_file"] == str(multi.edge_dictionary_file("robots-a"))
    acl = conf["access_control"]
    assert acl["default_permission"] == "deny"
    assert {p["id"] for p in acl["policies"]} == {"agent-1", "agent-2", "agent-3", "uplink"}
    assert {"id": "uplink", "interfaces": ["eth1"]} in acl["subjects"]
    hub = runtime_session.acl_rules(multi.fleet, multi.robots)
    swap = {"ingress": "egress", "egress": "ingress"}
    mirrored = {(swap[f], m, k) for r in (1, 2, 3) for f, m, k in _flows(hub, f"agent-{r}")}
    assert _flows(acl, "uplink") == mirrored
    assert _flows(acl, "agent-2") == _flows(hub, "agent-2")
    zenoh.Config.from_json5(json.dumps(conf))


def test_edge_options_are_checked(multi, run_dir):
    with pytest.raises(InputError, match="add --edge NAME"):
        runtime_session.router_config(multi, connect=["tcp/10.0.0.1:7447"])
    with pytest.raises(InputError, match="not part of this run"):
        runtime_session.router_config(multi, edge="robots-c", connect=["tcp/10.0.0.1:7447"], uplink_interfaces=["eth0"])
    with pytest.raises(InputError, match="needs the hub's endpoint"):
        runtime_session.router_config(multi, edge="robots-a", uplink_interfaces=["eth0"])
    with pytest.raises(InputError, match="uplink-interface"):
        runtime_session.router_config(multi, edge="robots-a", connect=["tcp/10.0.0.1:7447"])
    with pytest.raises(InputError, match="not a Zenoh locator"):
        runtime_session.router_config(run_dir, listen=["tcp/127.0.0.1:7447", "10.0.0.1:7447"])


def _phalanx(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, timeout=60, cwd=REPO, env=child_env()
    )


def test_cli_creates_a_multi_host_run_dir_and_prints_each_routers_config(tmp_path):
    run = tmp_path / "run"
    hub = _phalanx(
        "router",
        "--run-dir",
        str(run),
        "--edges",
        "robots-a=1,2,3",
        "--edges",
        "robots-b=4",
        "--listen",
        "tcp/127.0.0.1:7447",
        "--listen",
        "tcp/10.77.1.1:7447",
        "--print-config",
    )
    assert hub.returncode == 0, hub.stderr
    conf = json.loads(hub.stdout)
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7447", "tcp/10.77.1.1:7447"]
    assert runtime_session.load_run_dir(run).edges == EDGES
    edge = _phalanx(
        "router",
        "--run-dir",
        str(run),
        "--edge",
        "robots-b",
        "--connect",
        "tcp/10.77.2.1:7447",
        "--uplink-interface",
        "eth0",
        "--print-config",
    )
    assert edge.returncode == 0, edge.stderr
    assert json.loads(edge.stdout)["connect"]["endpoints"] == ["tcp/10.77.2.1:7447"]
    bad = _phalanx("router", "--run-dir", str(run), "--edge", "robots-b", "--print-config")
    assert bad.returncode == 2
    assert "needs the hub's endpoint" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.multiprocess
def test_an_edge_router_started_before_its_hub_connects_when_the_hub_comes(tmp_path):
    from tests.runtime.helpers import Collector, Process, free_port

    hub_port, edge_port = free_port(), free_port()
    run = runtime_session.create_run_dir(
        "t", [1], f"tcp/127.0.0.1:{edge_port}", path=tmp_path / "run", edges={"e": [1]}
    )
    router = [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path)]
    edge = Process(
        [*router, "--edge", "e", "--connect", f"tcp/127.0.0.1:{hub_port}", "--uplink-interface", "lo"],
        tmp_path / "edge.log",
    )
    hub = None
    try:
        assert edge.wait_for_log("router listening on", 20), edge.log_text()
        time.sleep(2.0)  # the hub is not there yet
        hub = Process([*router, "--listen", f"tcp/127.0.0.1:{hub_port}"], tmp_path / "hub.log")
        assert hub.wait_for_log("router listening on", 20), hub.log_text()
        got = Collector()
        with (
            runtime_session.open_client(run.credentials_file("agent-1")) as agent,
            runtime_session.open_client(run.credentials_file("world"), f"tcp/127.0.0.1:{hub_port}") as world,
        ):
            agent.declare_subscriber(keys.scan("t", 1), got)
            for _ in range(100):  # bounded: ~10 s
                world.put(keys.scan("t", 1), b"x")
                if got.wait_for(1, timeout_s=0.1):
                    break
            assert got.count() >= 1, "the edge router never reached the hub"
    finally:
        edge.stop()
        if hub is not None:
            hub.stop()


def test_edges_of_an_existing_run_dir_cannot_be_changed_silently(multi):
    from phalanx.runtime.router import prepare_run_dir

    assert prepare_run_dir(multi.path, edges=dict(EDGES)).edges == EDGES
    with pytest.raises(InputError, match="applies to a new run directory only"):
        prepare_run_dir(multi.path, edges={"robots-a": [1, 2, 3, 4]})
