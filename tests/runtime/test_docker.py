"""docker/: the compose file matches the scenario (no Docker engine runs here), the image's
entry point exists, and the plain shell launcher starts the same processes by hand."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from phalanx.runtime.launcher import compose_services, compose_yaml
from phalanx.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
SCENARIO_IN_IMAGE = "examples/paper_static_calibrated.toml"


def services(text: str) -> dict[str, str]:
    """Service name -> its block of compose.yaml (top-level keys under ``services:``)."""
    body = text.split("\nservices:\n", 1)[1]
    parts = re.split(r"^  ([A-Za-z0-9_-]+):\n", body, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts), 2)}


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(REPO / SCENARIO_IN_IMAGE)


def test_compose_file_is_the_one_generated_from_the_scenario(scenario):
    text = (DOCKER / "compose.yaml").read_text()
    assert text == compose_yaml(SCENARIO_IN_IMAGE, scenario), \
        "docker/compose.yaml is stale: regenerate it with phalanx.runtime.launcher.compose_yaml"


def test_compose_has_one_service_per_process_and_per_robot(scenario):
    svc = services((DOCKER / "compose.yaml").read_text())
    assert list(svc) == compose_services(scenario)
    assert sorted(n for n in svc if n.startswith("agent-")) == sorted(f"agent-{r.id}" for r in scenario.robots)
    for name, block in svc.items():
        cmds = re.findall(r"command: \[(.*)\]", block)
        assert len(cmds) == 1, f"{name}: one process per container"
    for r in scenario.robots:
        block = svc[f"agent-{r.id}"]
        assert f"--id, '{r.id}'" in block
        mounts = re.findall(r"'([^']+)'", block.split("volumes:")[1])
        assert mounts == [f"./run/credentials/agent-{r.id}.json:/run/phalanx/credentials.json:ro"], \
            f"agent {r.id} must see only its own credentials"


def test_compose_for_a_lattice_lists_every_agent():
    scn = load_scenario(REPO / SCENARIO_IN_IMAGE, ['formation.shape="lattice"', "formation.robots=9"])
    svc = services(compose_yaml(SCENARIO_IN_IMAGE, scn, ['formation.shape="lattice"', "formation.robots=9"]))
    assert [n for n in svc if n.startswith("agent-")] == [f"agent-{k}" for k in range(1, 10)]
    assert "formation.robots=9" in svc["agent-9"] and "formation.robots=9" in svc["world"]


def test_dockerfile_copies_what_exists_and_enters_the_runtime_verbs():
    text = (DOCKER / "Dockerfile").read_text()
    for src in re.findall(r"^COPY (.+?) \S+$", text, flags=re.M):
        for path in src.split():
            assert (REPO / path).exists(), f"Dockerfile copies {path}, which is missing"
    assert 'ENTRYPOINT ["phalanx"]' in text


def test_run_fleet_script_is_valid_shell():
    assert subprocess.run(["sh", "-n", str(DOCKER / "run-fleet.sh")]).returncode == 0
    assert os.access(DOCKER / "run-fleet.sh", os.X_OK)


@pytest.mark.multiprocess
def test_run_fleet_script_starts_every_process_by_hand(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHON=sys.executable, PORT=str(port), DURATION="8")
    done = subprocess.run(["sh", str(DOCKER / "run-fleet.sh"), str(REPO / SCENARIO_IN_IMAGE), str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    started = re.findall(r"run-fleet started name=(\S+)", done.stdout)
    assert started == ["router", "recorder", "world", "operator", "agent-1", "agent-2", "agent-3", "agent-4"]
    for k in range(1, 5):
        log = (tmp_path / "logs" / f"agent-{k}.log").read_text()
        assert f"agent {k} started" in log and f"agent {k} stopped" in log, log[-1500:]
    assert "recorder stopped" in (tmp_path / "logs" / "recorder.log").read_text()
