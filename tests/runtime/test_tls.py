"""TLS with client certificates (Zenoh's own mutual TLS) between two hosts (network namespaces).

The hub's router listens on ``tls/`` only and requires a client certificate signed by the run's
certificate authority; the ACL matches each user by its password, its session id and its
certificate's common name. An agent on the other host logs in with its own certificate and
drives its robot's key; a client with agent-2's password and session id but agent-1's
certificate reaches nothing, one without a certificate does not connect, and the router names
every session by its certificate.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from phalanx.runtime import session as runtime_session
from tests.runtime import netns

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


def make_certificates(d: Path, users: list[str], router_ip: str) -> tuple[Path, tuple[Path, Path], dict]:
    """A CA, the router's certificate (for ``router_ip``) and one per user (CN = the user)."""
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
             "-days", "2", "-subj", "/CN=phalanx-test-ca", cwd=d)  # fmt: skip
    pairs = {}
    for name, alt in [("router", f"IP:{router_ip}"), *((u, f"DNS:{u}") for u in users)]:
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
