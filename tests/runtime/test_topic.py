"""The monitor, a person's read-only identity, through a real router: it reads telemetry, the
operator's commands and the fleet's shape, never truth, world/meta or a scan, and publishes
nothing; ``phalanx topic list | echo | hz`` print what it reads (real processes)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.recording.codec import encode_json
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.world.model import fleet_shape
from tests.runtime.helpers import CONDITION_BOUND_S, PUT_SPACING_S, REPO, wait_until
from tests.wire.test_codec import operator, telemetry, truth

SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"


class Heard:
    def __init__(self):
        self.keys: list[str] = []

    def __call__(self, sample) -> None:
        self.keys.append(str(sample.key_expr))

    def count(self, key: str) -> int:
        return self.keys.count(key)


def shape_payload(fleet: str) -> bytes:
    return encode(fleet_shape(load_scenario(SCENARIO, [f'fleet="{fleet}"'])))


@pytest.mark.multiprocess
def test_the_monitor_reads_telemetry_op_and_shape_and_never_truth_meta_or_scans(router, open_client):
    f = router.run_dir.fleet
    monitor, world, agent1, op_session = (open_client(u) for u in ("monitor", "world", "agent-1", "operator"))
    heard = Heard()
    wanted = [keys.truth(f), keys.world_meta(f), keys.scan(f, 1), keys.scan(f, "*"), keys.world_shape(f)]
    wanted += [keys.telemetry(f, "*"), keys.op(f, 1)]
    subs = [monitor.declare_subscriber(k, heard) for k in wanted]
    at_agent = Heard()
    agent1.declare_subscriber(keys.op(f, 1), at_agent)
    shape, n = shape_payload(f), 10
    # each denied key is published just before an allowed one by the same session: once the
    # allowed samples are all in, the denied ones would have been too
    assert wait_until(
        lambda: (world.put(keys.world_shape(f), shape), heard.count(keys.world_shape(f)) > 0)[1], CONDITION_BOUND_S
    )
    for _ in range(n):
        time.sleep(PUT_SPACING_S)  # pace the publishers: the router's per-key limit drops a put that comes sooner
        world.put(keys.truth(f), encode(truth(n=3)))
        world.put(keys.scan(f, 1), b"scan")
        world.put(keys.world_meta(f), b"meta")
        world.put(keys.world_shape(f), shape)
        agent1.put(keys.telemetry(f, 1), encode(telemetry(robot=1, neighbors=(2, 3))))
        monitor.put(keys.op(f, 1), encode(operator(robot=1, neighbors=(2, 3))))  # denied (its own subscriber sees it)
        op_session.put(keys.op(f, 1), encode(operator(robot=1, neighbors=(2, 3))))
    assert wait_until(
        lambda: heard.count(keys.world_shape(f)) > n and heard.count(keys.telemetry(f, 1)) >= n, CONDITION_BOUND_S
    ), {k: heard.count(k) for k in set(heard.keys)}
    assert wait_until(lambda: heard.count(keys.op(f, 1)) >= n and at_agent.count(keys.op(f, 1)) >= n, CONDITION_BOUND_S)
    assert heard.count(keys.truth(f)) == heard.count(keys.world_meta(f)) == heard.count(keys.scan(f, 1)) == 0
    assert at_agent.count(keys.op(f, 1)) == n  # the operator's, none of the monitor's
    for s in subs:
        s.undeclare()


def start_publishing(open_client, fleet: str) -> tuple[threading.Event, threading.Thread]:
    """Agent 1 publishes telemetry every 20 ms (its seq counting up) until the event is set."""
    agent1 = open_client("agent-1")
    stop = threading.Event()

    def loop():
        seq = 0
        while not stop.wait(0.02):
            seq += 1
            agent1.put(keys.telemetry(fleet, 1), encode(telemetry(robot=1, neighbors=(2, 3), seq=seq, tick=seq)))

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return stop, thread


def topic(run_dir, *args: str) -> subprocess.CompletedProcess:
    creds = str(run_dir.credentials_file("monitor"))
    return subprocess.run(
        [sys.executable, "-m", "phalanx", "topic", *args, "--credentials", creds],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )


@pytest.mark.multiprocess
def test_topic_echo_list_and_hz_print_what_the_monitor_reads(router, open_client):
    f = router.run_dir.fleet
    stop, thread = start_publishing(open_client, f)
    try:
        echo = topic(router.run_dir, "echo", "telemetry/1", "--count", "3")
        listed = topic(router.run_dir, "list", "--duration", "1.5")
        rate = topic(router.run_dir, "hz", f"phalanx/{f}/telemetry/*", "--duration", "2.5")
    finally:
        stop.set()
        thread.join(timeout=5)
    assert echo.returncode == 0, echo.stderr
    lines = echo.stdout.splitlines()
    assert len(lines) == 3
    first = json.loads(lines[0])
    seq = first["seq"]
    assert [json.loads(x)["seq"] for x in lines] == [seq, seq + 1, seq + 2]
    assert first == json.loads(encode_json(telemetry(robot=1, neighbors=(2, 3), seq=seq, tick=seq)))
    assert listed.returncode == 0, listed.stderr
    assert f"{keys.telemetry(f, 1)}  Telemetry  count=" in listed.stdout
    assert rate.returncode == 0, rate.stderr
    assert f"{keys.telemetry(f, 1)}  " in rate.stdout and " Hz  n=" in rate.stdout


@pytest.mark.parametrize("key", ["truth", "world/meta", "scan/1", "scan/*", "cmd/1", "phalanx/other/telemetry/1"])
def test_topic_refuses_a_key_the_monitor_may_not_read(run_dir, key):
    res = CliRunner().invoke(app, ["topic", "echo", key, "--credentials", str(run_dir.credentials_file("monitor"))])
    assert res.exit_code == 2, res.output
    assert "the monitor may read only telemetry/*, op/*, world/shape" in res.output
    assert "Traceback" not in res.output


def test_topic_wants_the_monitors_credentials(run_dir):
    res = CliRunner().invoke(app, ["topic", "list", "--credentials", str(run_dir.credentials_file("view"))])
    assert res.exit_code == 2 and "belongs to 'view'" in res.output and "monitor.json" in res.output


def test_a_run_directory_has_the_monitors_credentials(run_dir):
    assert Path(run_dir.credentials_file("monitor")).exists()
