"""The fleet plan and what is rendered from it: the committed compose file is the rendering of
the paper square, every service runs `phalanx <role>` and mounts only its own files, the image
enters `phalanx`, and the plain shell launcher starts the plan's processes by hand."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.runtime import plan as fleet_plan
from phalanx.runtime.compose import compose_for, compose_plan, setup_compose_dir
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.load import load_scenario

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"


def body(text: str) -> dict:
    """The compose file's document, read by PyYAML (the reader docker-compose 1.29 uses)."""
    return yaml.safe_load(text)


def test_committed_compose_file_is_the_rendering_of_the_paper_square():
    assert (DOCKER / "compose.yaml").read_text() == compose_for(SCENARIO), (
        "docker/compose.yaml is stale: phalanx compose > docker/compose.yaml"
    )
    res = CliRunner().invoke(app, ["compose"])
    assert res.exit_code == 0 and res.stdout == (DOCKER / "compose.yaml").read_text()


def test_compose_services_are_the_plan_one_process_each_with_only_its_own_files():
    doc = body((DOCKER / "compose.yaml").read_text())
    plan = compose_plan(SCENARIO)[0]
    svc = doc["services"]
    assert list(svc) == ["setup", *plan.names]
    assert plan.names == ["router", "recorder", "world", "operator", "agent-1", "agent-2", "agent-3", "agent-4"]
    assert "name" not in doc and "version" not in doc  # docker-compose 1.29 rejects `name`
    for p in plan.processes:
        s = svc[p.name]
        assert p.argv[0] == "phalanx" and s["command"] == p.argv[1:]
        assert s["command"][0] == {"recorder": "record"}.get(p.role, p.role)
        assert s["init"] is True and s["stop_signal"] == "SIGINT"
        assert s["restart"] == p.restart == "on-failure"  # every role of the plan restarts (phalanx.roles)
        assert s["healthcheck"]["test"][:3] == ["CMD", "grep", "-qE"]  # no Python started per probe
        assert "ports" not in s, "the router's port is published only when asked (--publish)"
        if p.name != "router":
            assert s["depends_on"] == {"router": {"condition": "service_healthy"}}
            assert s["command"][s["command"].index("--endpoint") + 1] == "tcp/router:7447"
            assert s["volumes"][0] == f"./run/credentials/{p.user}.json:/run/phalanx/credentials.json:ro"
    for k in range(1, 5):
        s = svc[f"agent-{k}"]
        assert s["volumes"] == [
            f"./run/credentials/agent-{k}.json:/run/phalanx/credentials.json:ro",
            f"./run/agents/agent-{k}.json:/run/phalanx/agent.json:ro",
        ], f"agent {k} must see only its own credentials and its own config"
        assert s["command"][:3] == ["agent", "--config", "/run/phalanx/agent.json"]
        assert not any(a.endswith(".toml") for a in s["command"]), "an agent never gets the scenario"
    assert svc["recorder"]["volumes"][1] == "./out:/run/phalanx/out"
    assert svc["router"]["volumes"] == [
        "./run/run.json:/run/phalanx/run/run.json:ro",
        "./run/router:/run/phalanx/run/router:ro",
    ], "the router sees the run's description and its dictionary, not the clients' files"
    assert svc["setup"]["profiles"] == ["setup"] and svc["setup"]["user"] == "0:0"
    assert svc["setup"]["command"][:2] == ["compose", "paper_static_calibrated"]
    assert svc["world"]["command"][:2] == ["world", "paper_static_calibrated"]  # the image's packaged example


def test_compose_for_nine_agents_and_a_published_port():
    res = CliRunner().invoke(app, ["compose", str(SCENARIO), "--agents", "9", "--publish", "7450"])
    assert res.exit_code == 0, res.output
    svc = body(res.stdout)["services"]
    assert [n for n in svc if n.startswith("agent-")] == [f"agent-{k}" for k in range(1, 10)]
    assert "formation.robots=9" in svc["world"]["command"] and "formation.robots=9" in svc["setup"]["command"]
    assert svc["router"]["ports"] == ["127.0.0.1:7450:7447"]
    bad = CliRunner().invoke(app, ["compose", "--publish", "x:y"])
    assert bad.exit_code == 2 and "--publish" in bad.output and "Traceback" not in bad.output


def test_compose_of_a_scenario_outside_the_image_mounts_it(tmp_path):
    own = tmp_path / "mine.toml"
    own.write_text(SCENARIO.read_text())
    svc = body(compose_for(own))["services"]
    for name in ("world", "operator"):
        assert f"{own}:/run/phalanx/scenario.toml:ro" in svc[name]["volumes"]
        assert "/run/phalanx/scenario.toml" in svc[name]["command"]
    assert f"{own}:/run/phalanx/scenario.toml:ro" in svc["setup"]["volumes"]
    assert all("scenario.toml" not in v for v in svc["agent-1"]["volumes"])


def test_local_plan_is_what_up_spawns(tmp_path):
    from phalanx.runtime.launcher import COMMAND, Fleet

    fleet = Fleet(SCENARIO, [], port=free_port(), run_dir=tmp_path / "run")
    assert COMMAND == [sys.executable, "-m", "phalanx"]
    for p in fleet.plan.processes:
        assert fleet.argv(p.name) == [*COMMAND, *p.argv[1:]]
        if p.user:
            assert p.credentials == str(fleet.run.credentials_file(p.user))
    a2 = fleet.plan.process("agent-2")
    assert a2.argv == [
        "phalanx",
        "agent",
        "--config",
        str(fleet.run.path / "agents" / "agent-2.json"),
        "--credentials",
        str(fleet.run.path / "credentials" / "agent-2.json"),
    ]
    assert not any(str(SCENARIO) in a for p in fleet.plan.processes if p.role == "agent" for a in p.argv)


def test_agent_config_files_are_private_and_decode_to_the_agents_own_config(tmp_path):
    from phalanx.runtime.launcher import Fleet

    fleet = Fleet(SCENARIO, [], port=free_port(), run_dir=tmp_path / "run")
    scn = load_scenario(SCENARIO)
    assert oct((fleet.run.path / "agents").stat().st_mode & 0o777) == "0o700"
    for r in (1, 2, 3, 4):
        path = fleet.run.path / "agents" / f"agent-{r}.json"
        assert oct(path.stat().st_mode & 0o777) == "0o600"
        assert fleet_plan.read_agent_config(path) == agent_config(scn, r)
        other = [x for x in (1, 2, 3, 4) if x not in agent_config(scn, r).neighbors and x != r]
        text = path.read_text()
        assert '"range_bias_m"' not in text and '"position_m"' not in text, "no truth of any robot"
        assert all(f'"robot": {x}' not in text for x in other)


def test_agent_config_errors_name_the_file_and_the_fix(tmp_path):
    bad = tmp_path / "agent-1.json"
    bad.write_text('{"fleet": "paper"}')
    for path, words in ((tmp_path / "nope.json", "no such file"), (bad, "not an agent configuration")):
        res = CliRunner().invoke(app, ["agent", "--config", str(path), "--credentials", str(tmp_path / "c.json")])
        assert res.exit_code == 2 and words in res.output and "--config" in res.output
        assert "Traceback" not in res.output


def test_validate_plan_prints_the_plan_as_text_and_json():
    res = CliRunner().invoke(app, ["validate", str(SCENARIO), "--plan"])
    assert res.exit_code == 0, res.output
    assert "agent-3: role=agent user=agent-3 restart=on-failure after=router" in res.stdout
    assert "argv: phalanx agent --config '<run dir>/agents/agent-3.json'" in res.stdout
    res = CliRunner().invoke(
        app, ["validate", str(SCENARIO), "--plan", "--json", "--target", "compose", "--agents", "6"]
    )
    assert res.exit_code == 0, res.output
    plan = json.loads(res.stdout)
    assert [p["name"] for p in plan["processes"]][-1] == "agent-6"
    assert all(p["argv"][0] == "phalanx" for p in plan["processes"])
    assert plan == json.loads(fleet_plan.plan_to_json(compose_plan(SCENARIO, [], 6)[0]))


def test_compose_setup_writes_private_files_for_the_image_user(tmp_path):
    run = setup_compose_dir(SCENARIO, [], None, tmp_path, owner=f"{os.getuid()}:{os.getgid()}")
    assert run == tmp_path / "run"
    assert json.loads((run / "run.json").read_text())["endpoint"] == "tcp/router:7447"
    for p in [run, *run.rglob("*")]:
        mode = p.stat().st_mode & 0o777
        assert mode & 0o077 == 0 or p.name == "run.json", f"{p} is {oct(mode)}: readable by others"
    assert sorted(p.name for p in (run / "agents").iterdir()) == [f"agent-{k}.json" for k in range(1, 5)]
    again = setup_compose_dir(SCENARIO, [], None, tmp_path, owner=f"{os.getuid()}:{os.getgid()}")
    assert again == run  # a second setup replaces the run directory (fresh passwords)
    if os.getuid() == 0:
        setup_compose_dir(SCENARIO, [], None, tmp_path, owner="1000:1000")
        assert {(p.stat().st_uid, p.stat().st_gid) for p in [run, *run.rglob("*")]} == {(1000, 1000)}
        assert (tmp_path / "out").stat().st_uid == 1000


@pytest.mark.multiprocess
def test_health_probes_are_grep_over_the_socket_tables(tmp_path):
    from phalanx.runtime import health

    def ok(argv):
        return subprocess.run(argv, capture_output=True, timeout=10).returncode == 0

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        assert ok(health.listening_probe(port))
        with socket.create_connection(("127.0.0.1", port)):
            assert ok(health.connected_probe(port))
    table = tmp_path / "tcp"
    table.write_text(
        "  sl  local_address rem_address   st tx_queue\n"
        "   0: 0100007F:1D17 00000000:0000 0A 00000000:00000000\n"
        "   1: 0200000A:9C40 0300000A:1D17 01 00000000:00000000\n"
        "   2: 0200000A:1D18 0300000A:9C41 01 00000000:00000000\n"
    )
    assert ok(health.listening_probe(7447, [str(table)])) and ok(health.connected_probe(7447, [str(table)]))
    assert not ok(health.listening_probe(7448, [str(table)]))  # 1D18 is a local port, established
    assert not ok(health.connected_probe(7448, [str(table)]))


def test_dockerfile_has_a_base_argument_a_non_root_user_and_enters_phalanx():
    text = (DOCKER / "Dockerfile").read_text()
    for src in re.findall(r"^COPY (.+?) \S+$", text, flags=re.M):
        for path in src.split():
            assert (REPO / path).exists(), f"Dockerfile copies {path}, which is missing"
    assert re.search(r"^ARG BASE=python:3\.11-slim$", text, flags=re.M)
    assert re.search(r"^FROM \$\{BASE\}$", text, flags=re.M)
    assert 'ENTRYPOINT ["phalanx"]' in text
    assert re.search(r"^USER phalanx$", text, flags=re.M) and "--uid 1000" in text


@pytest.mark.multiprocess
def test_shell_scripts_are_valid_shell():
    for name in ("run-fleet.sh", "build-base.sh"):
        assert subprocess.run(["sh", "-n", str(DOCKER / name)]).returncode == 0
        assert os.access(DOCKER / name, os.X_OK)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.multiprocess
def test_run_fleet_script_starts_the_plan_by_hand(tmp_path):
    env = dict(os.environ, PHALANX=f"{sys.executable} -m phalanx", PORT=str(free_port()), DURATION="20")
    done = subprocess.run(
        ["sh", str(DOCKER / "run-fleet.sh"), str(SCENARIO), str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    started = re.findall(r"run-fleet started name=(\S+)", done.stdout)
    assert started == ["router", "recorder", "world", "operator", "agent-1", "agent-2", "agent-3", "agent-4"]
    lines = (tmp_path / "plan.sh").read_text().splitlines()
    assert lines[0].startswith("start router phalanx router --run-dir ")
    assert lines[-1] == (
        f"start agent-4 phalanx agent --config {tmp_path}/run/agents/agent-4.json "
        f"--credentials {tmp_path}/run/credentials/agent-4.json"
    )
    for k in range(1, 5):
        log = (tmp_path / "logs" / f"agent-{k}.log").read_text()
        assert f"agent {k} started" in log and f"agent {k} stopped" in log, log[-1500:]
    assert "recorder stopped" in (tmp_path / "logs" / "recorder.log").read_text()


def test_compose_multihost_puts_world_and_agents_on_two_networks_with_linked_routers():
    res = CliRunner().invoke(app, ["compose", "--multihost"])
    assert res.exit_code == 0, res.output
    doc = body(res.stdout)
    svc = doc["services"]
    assert doc["networks"] == {"hub": {}, "robots": {"internal": True}}
    assert list(svc) == [
        "setup",
        "router",
        "router-robots",
        "recorder",
        "world",
        "operator",
        "agent-1",
        "agent-2",
        "agent-3",
        "agent-4",
    ]
    for name in ("router", "recorder", "world", "operator"):
        assert svc[name]["networks"] == ["hub"]
    site = svc["router-robots"]
    assert site["networks"] == {"hub": {"priority": 200}, "robots": {"priority": 100}}  # hub first: eth0
    c = site["command"]
    assert c[c.index("--site") + 1] == "robots" and c[c.index("--connect") + 1] == "tcp/router:7447"
    assert c[c.index("--uplink-interface") + 1] == "eth0"
    assert "./run/credentials/router-robots.json:/run/phalanx/run/credentials/router-robots.json:ro" in site["volumes"]
    for k in range(1, 5):
        a = svc[f"agent-{k}"]
        assert a["networks"] == ["robots"] and a["depends_on"] == {"router-robots": {"condition": "service_healthy"}}
        assert a["command"][a["command"].index("--endpoint") + 1] == "tcp/router-robots:7447"
    assert "--multihost" in svc["setup"]["command"]
