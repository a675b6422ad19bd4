"""Linked routers let only the right flows through, on both ends of the link.

Two network namespaces joined by a veth pair: the hub (world) and one host of agents. Each
denial sits beside a positive control in the same run:

- site router ``robots-a`` (robots 1, 2): agent 1 behind it gets ``scan/1`` and not ``scan/2``;
  the world gets ``cmd/1`` and ``cmd/2`` across the link.
- a rogue router holding ``router-robots-b``'s password (robot 3) but with no ACL of its own:
  the hub still gives it ``scan/3`` only, and takes ``cmd/3`` only, not ``cmd/1``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from phalanx.runtime import session as runtime_session
from tests.runtime import netns

pytestmark = pytest.mark.multiprocess

ENDPOINT = "tcp/127.0.0.1:7447"
FLEET = "acl"

CLIENT = r"""
import json, sys, time
import zenoh
from phalanx.wire import keys
from phalanx.runtime import session as ws
role, arg, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
if role == "rogue":  # the rogue router's own user
    conf = {"mode": "client", "connect": {"endpoints": [arg], "timeout_ms": 5000},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": "rogue", "password": "rogue-password"}}}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
else:
    session = ws.open_client(arg, connect_timeout_ms=5000)
got = set()
with session:
    sub_keys = {"world": [keys.cmd("acl", "*")], "agent-1": [keys.scan("acl", 1), keys.scan("acl", 2)],
                "rogue": [keys.scan("acl", 1), keys.scan("acl", 3)]}[role]
    subs = [session.declare_subscriber(k, lambda s: got.add(str(s.key_expr) + "=" + s.payload.to_bytes().decode())) for k in sub_keys]
    pub_keys = {"world": [keys.scan("acl", r) for r in (1, 2, 3)], "agent-1": [keys.cmd("acl", 1)],
                "rogue": [keys.cmd("acl", 1), keys.cmd("acl", 3)]}[role]
    pubs = [session.declare_publisher(k) for k in pub_keys]
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for p in pubs:
            p.put(role.encode())
        time.sleep(0.05)
print("GOT " + json.dumps(sorted(got)), flush=True)
"""

ROGUE_ROUTER = r"""
import json, sys, time, zenoh
conf = json.loads(open(sys.argv[1]).read())
s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
print("rogue router up", flush=True)
time.sleep(float(sys.argv[2]))
s.close()
"""


def _got(proc) -> list[str]:
    proc.popen.wait(60)
    text = proc.log_text()
    line = [x for x in text.splitlines() if x.startswith("GOT ")]
    assert line, text
    return [k.split("/", 2)[2] for k in json.loads(line[-1][4:])]


def test_linked_routers_pass_only_each_hosts_flows(tmp_path: Path):
    reason = netns.unavailable()
    if reason:
        pytest.skip(f"several hosts need network namespaces: {reason}")
    run = runtime_session.create_run_dir(
        FLEET, [1, 2, 3], ENDPOINT, path=tmp_path / "run", sites={"robots-a": [1, 2], "robots-b": [3]}
    )
    phalanx = [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path)]
    with netns.Hosts("phxacl") as hosts:
        for h in ("hub", "a", "b"):
            hosts.add(h)
        hosts.link("hub", "a", "10.77.1.1", "10.77.1.2")
        hosts.link("hub", "b", "10.77.2.1", "10.77.2.2")
        hub = hosts.spawn(
            "hub",
            [*phalanx, "--listen", ENDPOINT, "--listen", "tcp/10.77.1.1:7447", "--listen", "tcp/10.77.2.1:7447"],
            tmp_path / "hub.log",
        )
        assert hub.wait_for_log("router listening on", 20), hub.log_text()
        site = hosts.spawn(
            "a",
            [
                *phalanx,
                "--site",
                "robots-a",
                "--connect",
                "tcp/10.77.1.1:7447",
                "--uplink-interface",
                hosts.iface("a", "hub"),
            ],
            tmp_path / "site.log",
        )
        assert site.wait_for_log("router listening on", 20), site.log_text()
        # the rogue: robots-b's password, everything else allowed on its side
        rogue_conf = runtime_session.router_config(
            run, site="robots-b", connect=["tcp/10.77.2.1:7447"], uplink_interfaces=[hosts.iface("b", "hub")]
        )
        del rogue_conf["access_control"]
        (tmp_path / "rogue-users.txt").write_text("rogue:rogue-password\n")
        rogue_conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "rogue-users.txt")
        (tmp_path / "rogue.json5").write_text(json.dumps(rogue_conf))
        rogue = hosts.spawn(
            "b",
            [sys.executable, "-c", ROGUE_ROUTER, str(tmp_path / "rogue.json5"), "40"],
            tmp_path / "rogue-router.log",
        )
        assert rogue.wait_for_log("rogue router up", 20), rogue.log_text()
        seconds = "6"
        world = hosts.spawn(
            "hub",
            [sys.executable, "-c", CLIENT, "world", str(run.credentials_file("world")), seconds],
            tmp_path / "world.log",
        )
        agent1 = hosts.spawn(
            "a",
            [sys.executable, "-c", CLIENT, "agent-1", str(run.credentials_file("agent-1")), seconds],
            tmp_path / "agent1.log",
        )
        intruder = hosts.spawn("b", [sys.executable, "-c", CLIENT, "rogue", ENDPOINT, seconds], tmp_path / "rogue.log")
        got_world, got_agent1, got_rogue = _got(world), _got(agent1), _got(intruder)
    assert got_agent1 == ["scan/1=world"]  # not scan/2: the site router's own ACL
    assert got_rogue == ["scan/3=world"]  # not scan/1: the hub's policy for router-robots-b
    assert got_world == ["cmd/1=agent-1", "cmd/3=rogue"]  # the rogue's cmd/1 refused by the hub
