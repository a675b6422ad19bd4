"""TLS with client certificates (Zenoh's own mutual TLS) between two hosts (network namespaces).

The hub's router listens on ``tls/`` only and requires a client certificate signed by the run's
certificate authority; the ACL matches each user by its password, its session id and its
certificate's common name. An agent on the other host logs in with its own certificate and
drives its robot's key; a client with agent-2's password and session id but agent-1's
certificate reaches nothing, one without a certificate does not connect, and the router names
every session by its certificate.

Site routers link to the hub the same way (``enable_site_tls``): the hub listens on ``tls/`` on
each site's link, a site router connects with its own certificate, and the hub's ACL matches it
by that certificate's common name as well as its password.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from phalanx.runtime import session as runtime_session
from tests.runtime import netns
from tests.runtime.helpers import wait_until

pytestmark = pytest.mark.multiprocess

FLEET = "tls"
HUB = "10.77.9.1"
ENDPOINT = f"tls/{HUB}:7447"

CLIENT = r"""
import json, sys, time, zenoh
from phalanx.runtime import session as ws
from phalanx.wire import keys
role, creds, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
c = ws.load_credentials(creds)
data = ws.client_config_dict(c)
if len(sys.argv) > 4:  # another user's certificate: "cert.pem,key.pem", or "none"
    if sys.argv[4] == "none":
        del data["transport"]["link"]["tls"]["connect_certificate"], data["transport"]["link"]["tls"]["connect_private_key"]
        data["transport"]["link"]["tls"]["enable_mtls"] = False
    else:
        cert, key = sys.argv[4].split(",")
        data["transport"]["link"]["tls"].update(connect_certificate=cert, connect_private_key=key)
try:
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(data)))
except zenoh.ZError as exc:
    print("REFUSED " + str(exc).splitlines()[0], flush=True)
    sys.exit(0)
got = set()
with session:
    if role == "world":
        session.declare_subscriber(keys.cmd(c.fleet, "*"), lambda s: got.add(s.payload.to_bytes().decode()))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if role != "world":
            session.put(keys.cmd(c.fleet, 2), role.encode())
        time.sleep(0.05)
print("GOT " + json.dumps(sorted(got)), flush=True)
"""


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certificates(d: Path, users: list[str], router_ip: str | list[str]) -> tuple[Path, tuple[Path, Path], dict]:
    """A CA, the router's certificate (for ``router_ip``, one address or several) and one per user (CN = the user)."""
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
             "-days", "2", "-subj", "/CN=phalanx-test-ca", cwd=d)  # fmt: skip
    pairs = {}
    router_alt = ",".join(f"IP:{a}" for a in ([router_ip] if isinstance(router_ip, str) else router_ip))
    for name, alt in [("router", router_alt), *((u, f"DNS:{u}") for u in users)]:
        (d / f"{name}.ext").write_text(f"subjectAltName={alt}\n")
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={name}", cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)  # fmt: skip
        pairs[name] = (d / f"{name}.pem", d / f"{name}.key")
    router = pairs.pop("router")
    return d / "ca.pem", router, pairs


def _result(proc) -> str:
    proc.popen.wait(60)
    lines = [x for x in proc.log_text().splitlines() if x.startswith(("GOT ", "REFUSED "))]
    assert lines, proc.log_text()
    return lines[-1]


def test_agents_over_tls_with_client_certificates_between_two_hosts(tmp_path: Path):
    reason = netns.unavailable()
    if reason:
        pytest.skip(f"several hosts need network namespaces: {reason}")
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command to make the test's certificates")
    run = runtime_session.create_run_dir(FLEET, [1, 2], "tcp/127.0.0.1:7447", path=tmp_path / "run")
    certs = tmp_path / "certs"
    certs.mkdir()
    ca, router_pair, clients = make_certificates(certs, run.users, HUB)
    run = runtime_session.enable_tls(run, ca, router_pair, clients, ENDPOINT)
    conf = runtime_session.router_config(run)
    assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
    assert {s["id"]: s.get("cert_common_names") for s in conf["access_control"]["subjects"]}["agent-2"] == ["agent-2"]
    with netns.Hosts("phxtls") as hosts:
        hosts.add("hub")
        hosts.add("a")
        hosts.link("hub", "a", HUB, "10.77.9.2")
        hub = hosts.spawn(
            "hub", [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path)], tmp_path / "hub.log"
        )
        assert hub.wait_for_log("router listening on tls/", 20), hub.log_text()
        seconds = "6"
        world = hosts.spawn(
            "hub",
            [sys.executable, "-c", CLIENT, "world", str(run.credentials_file("world")), seconds],
            tmp_path / "w.log",
        )
        assert hub.wait_for_log("router session user=world", 20), hub.log_text()
        agent = hosts.spawn(
            "a",
            [sys.executable, "-c", CLIENT, "agent-2", str(run.credentials_file("agent-2")), "3"],
            tmp_path / "a.log",
        )
        assert _result(agent) == "GOT []"
        other_cert = ",".join(str(p) for p in clients["agent-1"])
        wrong = hosts.spawn(
            "a",
            [sys.executable, "-c", CLIENT, "wrong-cert", str(run.credentials_file("agent-2")), "3", other_cert],
            tmp_path / "wrong.log",
        )
        no_cert = hosts.spawn(
            "a",
            [sys.executable, "-c", CLIENT, "no-cert", str(run.credentials_file("agent-1")), "3", "none"],
            tmp_path / "nocert.log",
        )
        got_wrong, got_none, got_world = _result(wrong), _result(no_cert), _result(world)
    text = hub.log_text()
    assert got_world == 'GOT ["agent-2"]', got_world  # neither the wrong certificate's puts nor the others'
    assert got_wrong == "GOT []"  # it connected (a valid certificate) but matches no subject
    assert got_none.startswith("REFUSED"), got_none
    assert "router session user=agent-2 zid=" in text and "(certificate)" in text
    # the wrong-certificate session is named by its certificate, and the mismatch is told
    assert "router mismatched session zid=" in text and "agent-2's session id with agent-1's certificate" in text


WORLD = r"""
import sys, time
from phalanx.runtime import session as ws
from phalanx.wire import keys
c = ws.load_credentials(sys.argv[1])
heard = set()
def hear(sample):
    sender = sample.payload.to_bytes().decode()
    if sender not in heard:
        heard.add(sender)
        print("HEARD " + sender, flush=True)
with ws.open_client(sys.argv[1]) as session:
    session.declare_subscriber(keys.cmd(c.fleet, "*"), hear)
    print("LISTENING", flush=True)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        time.sleep(0.1)
"""

AGENT = r"""
import sys, time
from phalanx.runtime import session as ws
from phalanx.wire import keys
c = ws.load_credentials(sys.argv[1])
robot = int(c.user.split("-")[1])
with ws.open_client(sys.argv[1], connect_timeout_ms=20000) as session:
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        session.put(keys.cmd(c.fleet, robot), c.user.encode())
        time.sleep(0.05)
"""

SITE_HUB = {"a": "10.77.8.1", "b": "10.77.7.1"}
SITE_ADDR = {"a": "10.77.8.2", "b": "10.77.7.2"}


def test_site_routers_link_to_the_hub_over_tls_and_are_matched_by_their_certificate(tmp_path: Path):
    """Agent 2 behind site ``a`` drives ``cmd/2`` at the hub's world over the TLS uplink. Site
    ``b``'s router connects with a valid certificate of the CA but site ``a``'s (another
    common name): its link comes up, and agent 3 behind it reaches nothing; with its own
    certificate (the positive control) it does. A site router given a plain ``tcp/`` hub
    endpoint in a TLS run is refused with one line."""
    reason = netns.unavailable()
    if reason:
        pytest.skip(f"several hosts need network namespaces: {reason}")
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command to make the test's certificates")
    run = runtime_session.create_run_dir(
        FLEET, [1, 2, 3], "tcp/127.0.0.1:7447", path=tmp_path / "run", sites={"a": [2], "b": [3]}
    )
    certs = tmp_path / "certs"
    certs.mkdir()
    ca, hub_pair, pairs = make_certificates(certs, ["router-a", "router-b"], list(SITE_HUB.values()))
    sites = {"a": pairs["router-a"], "b": pairs["router-b"]}
    run = runtime_session.enable_site_tls(run, ca, hub_pair, sites)
    hub_conf = runtime_session.router_config(run)
    subjects = {s["id"]: s for s in hub_conf["access_control"]["subjects"]}
    assert subjects["router-a"]["cert_common_names"] == ["router-a"]
    assert "cert_common_names" not in subjects["world"]  # the hub's own clients stay on loopback TCP
    assert run.endpoint == "tcp/127.0.0.1:7447" and run.credentials("agent-2").tls is None
    # site b's host holds a copy of the run directory whose certificate is site a's
    run_b = tmp_path / "run-b"
    shutil.copytree(run.path, run_b)
    creds_b = run_b / "credentials" / "router-b.json"
    own_b = creds_b.read_text()
    wrong = json.loads(own_b)
    wrong["tls"].update(connect_certificate=str(pairs["router-a"][0]), connect_private_key=str(pairs["router-a"][1]))
    creds_b.write_text(json.dumps(wrong))

    def site_router(hosts, site: str, run_path: Path, log: str, hub: str | None = None):
        argv = [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run_path), "--site", site]
        argv += ["--connect", hub or f"tls/{SITE_HUB[site]}:7447", "--uplink-interface", hosts.iface(site, "hub")]
        return hosts.spawn(site, [*argv, "--listen", "tcp/127.0.0.1:7447"], tmp_path / log)

    def linked(hosts, site: str) -> bool:
        return f"{SITE_ADDR[site]}:" in hosts.run("hub", ["ss", "-tnH", "state", "established"])

    with netns.Hosts("phxstls") as hosts:
        hosts.add("hub")
        for site in SITE_HUB:
            hosts.add(site)
            hosts.link("hub", site, SITE_HUB[site], SITE_ADDR[site])
        listen = [x for a in SITE_HUB.values() for x in ("--listen", f"tls/{a}:7447")]
        hub = hosts.spawn(
            "hub",
            [sys.executable, "-m", "phalanx", "router", "--run-dir", str(run.path), "--listen", run.endpoint, *listen],
            tmp_path / "hub.log",
        )
        assert hub.wait_for_log(f"router listening on {run.endpoint} tls/", 20), hub.log_text()
        world = hosts.spawn(
            "hub", [sys.executable, "-c", WORLD, str(run.credentials_file("world")), "90"], tmp_path / "world.log"
        )
        assert world.wait_for_log("LISTENING", 30), world.log_text()
        plain = site_router(hosts, "a", run.path, "plain.log", hub=f"tcp/{SITE_HUB['a']}:7447")
        assert plain.popen.wait(30) == 2, plain.log_text()
        assert "connect to the hub over TLS" in plain.log_text() and "Traceback" not in plain.log_text()
        site_a = site_router(hosts, "a", run.path, "site-a.log")
        site_b = site_router(hosts, "b", run_b, "site-b-wrong.log")
        for proc in (site_a, site_b):
            assert proc.wait_for_log("router listening on", 20), proc.log_text()
        agent3_file = run_b / "credentials" / "agent-3.json"
        agents = [
            hosts.spawn(
                "a", [sys.executable, "-c", AGENT, str(run.credentials_file("agent-2")), "60"], tmp_path / "a2.log"
            ),
            hosts.spawn("b", [sys.executable, "-c", AGENT, str(agent3_file), "60"], tmp_path / "a3.log"),
        ]
        assert world.wait_for_log("HEARD agent-2", 40), world.log_text() + hub.log_text() + site_a.log_text()
        assert wait_until(lambda: linked(hosts, "b"), 20), "site b's router never linked to the hub"
        assert wait_until(lambda: "HEARD agent-3" in world.log_text(), 3.0) is False, (
            "agent 3 reached the hub through a site router holding another site's certificate"
        )
        site_b.stop()
        creds_b.write_text(own_b)
        site_b = site_router(hosts, "b", run_b, "site-b.log")
        assert world.wait_for_log("HEARD agent-3", 40), world.log_text() + site_b.log_text()
        for proc in agents:
            proc.stop()
