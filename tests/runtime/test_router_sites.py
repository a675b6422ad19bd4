"""A fleet over several hosts: site routers in the run directory, their configs and ACLs.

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

SITES = {"robots-a": [1, 2, 3], "robots-b": [4]}


@pytest.fixture
def multi(tmp_path):
    return runtime_session.create_run_dir("paper", [1, 2, 3, 4], path=tmp_path / "run", sites=SITES)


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


def test_run_dir_has_a_site_user_and_a_dictionary_of_only_its_agents(multi):
    assert multi.sites == SITES
    assert multi.users[-2:] == ["router-robots-a", "router-robots-b"]
    assert runtime_session.load_run_dir(multi.path) == multi
    full = dict(line.split(":", 1) for line in multi.dictionary_file.read_text().splitlines())
    assert set(full) == set(multi.users)
    for site, robots in SITES.items():
        path = multi.site_dictionary_file(site)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        local = dict(line.split(":", 1) for line in path.read_text().splitlines())
        assert local == {f"agent-{r}": full[f"agent-{r}"] for r in robots}  # no world, operator, router password
    assert not any(pw in (multi.path / "run.json").read_text() for pw in full.values())


def test_bad_sites_name_the_fix(tmp_path):
    with pytest.raises(InputError, match="robot 5 is not in the fleet"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, sites={"a": [5]})
    with pytest.raises(InputError, match="behind two site routers"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, sites={"a": [1], "b": [1, 2]})
    with pytest.raises(InputError, match="site router name"):
        runtime_session.create_run_dir("f", [1, 2], base=tmp_path, sites={"A b": [1]})
    assert runtime_session.parse_site("robots-a=1,2,3") == ("robots-a", [1, 2, 3])
    for bad in ("robots-a", "robots-a=", "robots-a=x", "=1"):
        with pytest.raises(InputError):
            runtime_session.parse_site(bad)


def test_hub_gives_a_site_router_exactly_its_agents_flows(multi):
    acl = runtime_session.acl_rules(multi.fleet, multi.robots, multi.sites)
    subject = next(s for s in acl["subjects"] if s["id"] == "router-robots-a")
    assert subject == {"id": "router-robots-a", "usernames": ["router-robots-a"]}
    union = set().union(*(_flows(acl, f"agent-{r}") for r in SITES["robots-a"]))
    assert _flows(acl, "router-robots-a") == union
    assert ("egress", "put", keys.scan("paper", 4)) not in union
    assert _flows(acl, "router-robots-b") == _flows(acl, "agent-4")


def test_site_router_acl_has_its_agents_and_a_mirrored_uplink(multi):
    conf = runtime_session.router_config(
        multi, site="robots-a", connect=["tcp/10.77.1.1:7447"], uplink_interfaces=["eth1"], listen="tcp/127.0.0.1:7447"
    )
    assert conf["connect"]["endpoints"] == ["tcp/10.77.1.1:7447"]
    usrpwd = conf["transport"]["auth"]["usrpwd"]
    assert usrpwd["user"] == "router-robots-a"
    assert usrpwd["password"] == multi.password("router-robots-a")
    assert usrpwd["dictionary_file"] == str(multi.site_dictionary_file("robots-a"))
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


def test_site_options_are_checked(multi, run_dir):
    with pytest.raises(InputError, match="add --site NAME"):
        runtime_session.router_config(multi, connect=["tcp/10.0.0.1:7447"])
    with pytest.raises(InputError, match="not part of this run"):
        runtime_session.router_config(multi, site="robots-c", connect=["tcp/10.0.0.1:7447"], uplink_interfaces=["eth0"])
    with pytest.raises(InputError, match="needs the hub's endpoint"):
        runtime_session.router_config(multi, site="robots-a", uplink_interfaces=["eth0"])
    with pytest.raises(InputError, match="uplink-interface"):
        runtime_session.router_config(multi, site="robots-a", connect=["tcp/10.0.0.1:7447"])
    with pytest.raises(InputError, match="not a Zenoh locator"):
        runtime_session.router_config(run_dir, listen=["tcp/127.0.0.1:7447", "10.0.0.1:7447"])


def _phalanx(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "phalanx", *args], capture_output=True, text=True, timeout=60, cwd=REPO, env=child_env()
    )


@pytest.mark.multiprocess
def test_cli_creates_a_multi_host_run_dir_and_prints_each_routers_config(tmp_path):
    run = tmp_path / "run"
    hub = _phalanx(
        "router",
        "--run-dir",
        str(run),
        "--sites",
        "robots-a=1,2,3",
        "--sites",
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
    assert runtime_session.load_run_dir(run).sites == SITES
    site = _phalanx(
        "router",
        "--run-dir",
        str(run),
        "--site",
        "robots-b",
        "--connect",
        "tcp/10.77.2.1:7447",
        "--uplink-interface",
        "eth0",
        "--print-config",
    )
    assert site.returncode == 0, site.stderr
    assert json.loads(site.stdout)["connect"]["endpoints"] == ["tcp/10.77.2.1:7447"]
    bad = _phalanx("router", "--run-dir", str(run), "--site", "robots-b", "--print-config")
    assert bad.returncode == 2
    assert "needs the hub's endpoint" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.multiprocess
def test_a_site_router_started_before_its_hub_connects_when_the_hub_comes(tmp_path):
    from tests.runtime.helpers import Collector, Process, free_port

    hub_port, site_port = free_port(), free_port()
    run = runtime_session.create_run_dir(
        "t", [1], f"tcp/127.0.0.1:{site_port}", path=tmp_path / "run", sites={"e": [1]}
    )
    router = [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path)]
    site = Process(
        [*router, "--site", "e", "--connect", f"tcp/127.0.0.1:{hub_port}", "--uplink-interface", "lo"],
        tmp_path / "site.log",
    )
    hub = None
    try:
        assert site.wait_for_log("router listening on", 20), site.log_text()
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
            assert got.count() >= 1, "the site router never reached the hub"
    finally:
        site.stop()
        if hub is not None:
            hub.stop()


def test_sites_of_an_existing_run_dir_cannot_be_changed_silently(multi):
    from phalanx.runtime.router import prepare_run_dir

    assert prepare_run_dir(multi.path, sites=dict(SITES)).sites == SITES
    with pytest.raises(InputError, match="applies to a new run directory only"):
        prepare_run_dir(multi.path, sites={"robots-a": [1, 2, 3, 4]})


def test_the_old_flags_edge_and_edges_still_name_site_routers_and_errors_name_the_new_ones(tmp_path):
    from typer.testing import CliRunner

    from phalanx.cli import app

    runner = CliRunner()
    old, new = tmp_path / "old", tmp_path / "new"
    for run, flag in ((old, "--edges"), (new, "--sites")):
        out = runner.invoke(
            app, ["router", "--run-dir", str(run), flag, "robots-a=1,2,3", flag, "robots-b=4", "--print-config"]
        )
        assert out.exit_code == 0, out.output
    assert runtime_session.load_run_dir(old).sites == runtime_session.load_run_dir(new).sites == SITES
    for flag in ("--edge", "--site"):
        args = ["router", "--run-dir", str(new), flag, "robots-b", "--connect", "tcp/10.77.2.1:7447"]
        out = runner.invoke(app, [*args, "--uplink-interface", "eth0", "--print-config"])
        assert out.exit_code == 0, out.output
        assert json.loads(out.stdout)["connect"]["endpoints"] == ["tcp/10.77.2.1:7447"]
    unknown = runner.invoke(
        app,
        [
            "router",
            "--run-dir",
            str(new),
            "--site",
            "robots-c",
            "--connect",
            "tcp/10.77.2.1:7447",
            "--uplink-interface",
            "eth0",
            "--print-config",
        ],
    )
    assert unknown.exit_code == 2
    assert "--sites NAME=ID,ID" in unknown.output and "--edge " not in unknown.output
    help_text = runner.invoke(app, ["router", "--help"]).output
    assert "--sites" in help_text and "--edge" not in help_text  # the old names are hidden
