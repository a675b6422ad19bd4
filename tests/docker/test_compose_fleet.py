"""The fleet in containers, end to end: the committed docker/compose.yaml run by each Compose
that is installed (``docker compose`` v2, Debian's ``docker-compose`` 1.29).

The image is built from this tree (``docker build --network host``) on ``python:3.11-slim``
when that can be had, else on a base made from Debian packages (docker/build-base.sh, cached
by its tag, so the second run is fast). Then, per Compose: ``run --rm setup``, ``up -d``, the
paper square until the recording (read while it is written) shows what is checked below on two
reads in a row, at most a minute, ``stop`` (SIGINT, every process exits 0), ``down``. Checked:
every container healthy; each agent container's only TCP connection is to the router's
container; the recording written to the host shows the square settled and every mu-hat near
its true value; nothing of the project (containers, networks) is left. The second fleet is
``phalanx compose --multihost``: world and agents on two networks, a router on each, the
routers linked; the same checks, and each agent's only connection is to its site router.

A Docker daemon is started for the session when none runs and ``dockerd`` can be run (root),
and stopped afterwards; without one the tests skip and say why.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.runtime.helpers import wait_until

pytestmark = [pytest.mark.docker, pytest.mark.multiprocess, pytest.mark.timeout(900)]

REPO = Path(__file__).resolve().parents[2]
IMAGE = "phalanx:latest"
DEFAULT_BASE = "python:3.11-slim"
DEBIAN_BASE = "phalanx-base:bookworm"
RUN_S = 60.0
"""How long the fleet runs at most once every container is up [s]: it is stopped as soon as its
recording shows the square settled and every mu-hat converged."""
MULTIHOST_RUN_S = 45.0
"""The same for the two-network fleet (it settles in the first seconds; this keeps CI short)."""
RECORDING_POLL_S = 2.0
"""How often the recording is read while the fleet runs [s] (the recorder flushes about once a second)."""
HEALTHY_TIMEOUT_S = 90.0


def sh(argv: list[str], timeout: float, cwd: Path | None = None, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL)
    if check and done.returncode != 0:
        raise AssertionError(
            f"{' '.join(argv)} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        )
    return done


def daemon_answers() -> bool:
    if shutil.which("docker") is None:
        return False
    try:
        return sh(["docker", "info"], 15, check=False).returncode == 0
    except subprocess.TimeoutExpired:
        return False


@pytest.fixture(scope="session")
def docker_daemon(tmp_path_factory):
    """A Docker daemon that answers: the running one, or one started here (and stopped after)."""
    if daemon_answers():
        yield
        return
    if shutil.which("dockerd") is None or os.geteuid() != 0 or shutil.which("docker") is None:
        pytest.skip(
            "no Docker daemon runs and none can be started here (needs root and Debian's docker.io: "
            "bash .ci/install-docker)"
        )
    log_path = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            ["dockerd"], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
    deadline = time.monotonic() + 60
    while not daemon_answers():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait(10)
            pytest.skip(f"dockerd could not start here: {log_path.read_text()[-600:]}")
        time.sleep(0.5)
    try:
        yield
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def compose_tools() -> list[tuple[str, list[str]]]:
    out = []
    if (
        shutil.which("docker")
        and subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=20).returncode == 0
    ):
        out.append(("v2", ["docker", "compose"]))
    if shutil.which("docker-compose"):
        out.append(("v1", ["docker-compose"]))
    return out


@pytest.fixture(scope="session")
def image(docker_daemon) -> dict:
    """Build the image from this tree; returns the seconds each step took and the image's size."""
    times = {}
    t = time.monotonic()
    base = DEFAULT_BASE
    if sh(["docker", "image", "inspect", base], 30, check=False).returncode != 0:
        try:
            pulled = sh(["docker", "pull", base], 60, check=False).returncode == 0
        except subprocess.TimeoutExpired:
            pulled = False
        if not pulled:
            base = DEBIAN_BASE
            sh(["sh", str(REPO / "docker" / "build-base.sh"), base], 600)
    times["base_s"] = time.monotonic() - t
    t = time.monotonic()
    sh(
        [
            "docker",
            "build",
            "--network",
            "host",
            "--build-arg",
            f"BASE={base}",
            "-f",
            "docker/Dockerfile",
            "-t",
            IMAGE,
            ".",
        ],
        900,
        cwd=REPO,
    )
    times["build_s"] = time.monotonic() - t
    size = int(sh(["docker", "image", "inspect", "-f", "{{.Size}}", IMAGE], 30).stdout.strip())
    print(
        f"\nimage {IMAGE} on {base}: {size / 1e6:.0f} MB; base {times['base_s']:.1f} s, build {times['build_s']:.1f} s"
    )
    return {"base": base, "size": size, **times}


def test_image_runs_phalanx_as_a_non_root_user_with_the_examples_inside(image):
    assert sh(["docker", "run", "--rm", "--entrypoint", "id", IMAGE, "-u"], 60).stdout.strip() == "1000"
    done = sh(["docker", "run", "--rm", "--network", "none", IMAGE, "validate", "paper_office_motion"], 120)
    assert ": ok: fleet=" in done.stdout
    names = sh(["docker", "run", "--rm", "--network", "none", IMAGE, "examples"], 120).stdout
    assert "paper_static_calibrated (default)" in names
    entry = json.loads(sh(["docker", "image", "inspect", "-f", "{{json .Config.Entrypoint}}", IMAGE], 30).stdout)
    assert entry == ["phalanx"]


def project_containers(project: str, all_: bool = True) -> list[str]:
    argv = ["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}"]
    return sh(argv + (["-a"] if all_ else []), 30).stdout.split()


def project_networks(project: str) -> list[str]:
    return sh(
        ["docker", "network", "ls", "-q", "--filter", f"label=com.docker.compose.project={project}"], 30
    ).stdout.split()


def inspect(ids: list[str]) -> list[dict]:
    return json.loads(sh(["docker", "inspect", *ids], 30).stdout) if ids else []


def service(c: dict) -> str:
    return c["Config"]["Labels"]["com.docker.compose.service"]


def ip_of(c: dict) -> set[str]:
    return {n["IPAddress"] for n in c["NetworkSettings"]["Networks"].values()}


def established(container: str) -> list[tuple[str, int]]:
    """Remote (address, port) of every established TCP connection in a container's namespace."""
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        text = sh(["docker", "exec", container, "cat", table], 30).stdout
        for line in text.splitlines()[1:]:
            f = line.split()
            if len(f) < 4 or f[3] != "01":
                continue
            addr, port = f[2].split(":")
            raw = bytes.fromhex(addr)
            if len(raw) == 4:
                host = socket.inet_ntop(socket.AF_INET, raw[::-1])
            else:  # four little-endian 32-bit words
                host = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))
                host = host.removeprefix("::ffff:")
            out.append((host, int(port, 16)))
    return out


TOOLS = compose_tools()


def fleet_run(tool, compose_file: Path, tmp_path: Path, services: list[str], run_s: float = RUN_S) -> dict:
    """setup, up -d, wait until every service is healthy, look at the containers (their
    connections, their eth0), run until the recording passes :func:`shortfalls` (at most
    ``run_s`` [s] from ``up``), stop, down; returns what was seen."""
    project = f"phalanx-e2e-{os.getpid()}-{len(tool)}-{compose_file.stem}"
    compose = [*tool, "-p", project, "-f", str(compose_file)]
    t0 = time.monotonic()
    seen: dict = {}
    try:
        sh([*compose, "run", "--rm", "setup"], 180, cwd=tmp_path)
        for p in [tmp_path / "run", *(tmp_path / "run").rglob("*")]:
            assert p.stat().st_uid == 1000, f"{p} is not the image user's"
            assert p.name == "run.json" or p.stat().st_mode & 0o077 == 0, f"{p} is readable by others"
        sh([*compose, "up", "-d"], 180, cwd=tmp_path)
        t_up = time.monotonic()
        deadline = t_up + HEALTHY_TIMEOUT_S
        while True:
            running = inspect(project_containers(project, all_=False))
            health = {service(c): c["State"].get("Health", {}).get("Status") for c in running}
            if len(health) == len(services) and set(health.values()) == {"healthy"}:
                break
            assert time.monotonic() < deadline, f"not every container became healthy: {health}"
            time.sleep(2.0)
        seen["healthy_s"] = time.monotonic() - t_up
        seen["by_service"] = by_service = {service(c): c for c in running}
        assert sorted(by_service) == sorted(services)
        seen["connections"] = {name: established(c["Id"]) for name, c in by_service.items()}
        seen["eth0"] = {
            name: sh(["docker", "exec", c["Id"], "cat", "/sys/class/net/eth0/address"], 30).stdout.strip()
            for name, c in by_service.items()
        }
        recording = tmp_path / "out" / "run.mcap"
        passes = 0

        def converged() -> bool:
            """The recording passes on two reads in a row (RECORDING_POLL_S apart)."""
            nonlocal passes
            try:
                ok = not shortfalls(report_of(recording), time.monotonic() - t_up)
            except Exception:  # noqa: BLE001 - a recording being written may not parse yet: poll again
                ok = False
            passes = passes + 1 if ok else 0
            return passes >= 2

        wait_until(converged, max(0.0, t_up + run_s - time.monotonic()), RECORDING_POLL_S)
        seen["ran_s"] = time.monotonic() - t_up
        sh([*compose, "stop", "-t", "15"], 180, cwd=tmp_path)
        seen["states"] = inspect(project_containers(project))
    finally:
        sh([*compose, "down", "-t", "5"], 180, cwd=tmp_path, check=False)
    seen["elapsed_s"] = time.monotonic() - t0
    assert project_containers(project) == [] and project_networks(project) == [], "down left something behind"
    codes = {service(c): c["State"]["ExitCode"] for c in seen["states"]}
    assert codes == dict.fromkeys(services, 0), f"unclean stops: {codes}"
    return seen


def report_of(path: Path):
    from phalanx.analysis.report import compute_report
    from phalanx.recording import read_recording

    return compute_report(read_recording(path))


def shortfalls(rep, ran_s: float) -> list[str]:
    """What the report of a run of ``ran_s`` [s] since ``up`` lacks: a recording of the run (all
    but the containers' start), the square settled and within 20 mm, every mu-hat within 3 mm."""
    out = []
    if not rep.duration_s > ran_s - 15:
        out.append(f"recording of {rep.duration_s:.1f} s for a run of {ran_s:.1f} s")
    if rep.settling_time_s is None:
        out.append("the square never settled")
    if not rep.final_shape_error_m < 0.02:
        out.append(f"final shape error {rep.final_shape_error_m * 1e3:.1f} mm")
    for e in rep.edges:
        if e.mu_hat_m is None or not abs(e.mu_hat_m - e.mu_true_m) < 0.003:
            out.append(f"edge {e.edge}: mu_hat {e.mu_hat_m} vs true {e.mu_true_m}")
    return out


def check_recording(path: Path, label: str, seen: dict) -> None:
    rep = report_of(path)
    print(
        f"\n{label}: healthy after {seen['healthy_s']:.1f} s, ran {seen['ran_s']:.1f} s, "
        f"whole test {seen['elapsed_s']:.1f} s, recording {rep.duration_s:.1f} s, settling {rep.settling_time_s}, "
        f"max |mu_hat - mu_true| {max(abs(e.mu_hat_m - e.mu_true_m) for e in rep.edges) * 1e3:.2f} mm"
    )
    missing = shortfalls(rep, seen["ran_s"])
    assert not missing, missing


def networks_of(c: dict) -> dict[str, dict]:
    """Compose network name (without the project prefix) -> the container's endpoint on it."""
    return {n.split("_", 1)[-1] if "_" in n else n: v for n, v in c["NetworkSettings"]["Networks"].items()}


AGENTS = ["agent-1", "agent-2", "agent-3", "agent-4"]
ONE_HOST = ["router", "recorder", "world", "operator", *AGENTS]


@pytest.mark.parametrize("tool", [t for _, t in TOOLS] or [None], ids=[n for n, _ in TOOLS] or ["none"])
def test_compose_fleet_runs_settles_and_leaves_nothing(tool, image, tmp_path):
    if tool is None:
        pytest.skip("neither `docker compose` nor `docker-compose` is installed (bash .ci/install-docker)")
    shutil.copy(REPO / "docker" / "compose.yaml", tmp_path / "compose.yaml")
    seen = fleet_run(tool, tmp_path / "compose.yaml", tmp_path, ONE_HOST)
    by_service = seen["by_service"]
    router_ips = ip_of(by_service["router"])
    for a in AGENTS:
        conns = seen["connections"][a]
        assert conns and all(host in router_ips and port == 7447 for host, port in conns), (
            f"{a} has connections {conns}; only the router's {router_ips} port 7447 allowed"
        )
        mounts = sorted(m["Destination"] for m in by_service[a]["Mounts"])
        assert mounts == ["/run/phalanx/agent.json", "/run/phalanx/credentials.json"], mounts
    check_recording(tmp_path / "out" / "run.mcap", f"compose {' '.join(tool)}", seen)


@pytest.mark.parametrize("tool", [t for _, t in TOOLS][-1:] or [None], ids=[n for n, _ in TOOLS][-1:] or ["none"])
def test_compose_fleet_across_two_networks_with_linked_routers(tool, image, tmp_path):
    """World and agents on two networks, a router on each, the routers linked (--multihost)."""
    if tool is None:
        pytest.skip("neither `docker compose` nor `docker-compose` is installed (bash .ci/install-docker)")
    if "--site" not in sh(["docker", "run", "--rm", "--network", "none", IMAGE, "router", "--help"], 120).stdout:
        pytest.skip("this Phalanx's router has no --site (linked routers)")
    done = subprocess.run(
        [sys.executable, "-m", "phalanx", "compose", "--multihost"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    (tmp_path / "compose.yaml").write_text(done.stdout)
    seen = fleet_run(tool, tmp_path / "compose.yaml", tmp_path, ["router-robots", *ONE_HOST], MULTIHOST_RUN_S)
    by_service = seen["by_service"]
    nets = {name: networks_of(c) for name, c in by_service.items()}
    for name in ("router", "world", "recorder", "operator"):
        assert list(nets[name]) == ["hub"], (name, list(nets[name]))
    for a in AGENTS:
        assert list(nets[a]) == ["robots"], (a, list(nets[a]))
    assert sorted(nets["router-robots"]) == ["hub", "robots"]
    assert seen["eth0"]["router-robots"] == nets["router-robots"]["hub"]["MacAddress"], (
        "the site router's eth0 (its --uplink-interface) must be its link to the hub"
    )
    site_ip = nets["router-robots"]["robots"]["IPAddress"]
    hub_ip = nets["router"]["hub"]["IPAddress"]
    for a in AGENTS:
        conns = seen["connections"][a]
        assert conns and all(c == (site_ip, 7447) for c in conns), f"{a}: {conns}, only {site_ip}:7447 allowed"
    assert (hub_ip, 7447) in seen["connections"]["router-robots"], "the site router is not linked to the hub"
    check_recording(tmp_path / "out" / "run.mcap", f"two networks, {' '.join(tool)}", seen)
