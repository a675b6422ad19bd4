"""``phalanx play``: a recording put back onto a real router as the replay identity, and one robot
re-run against its recorded scans (real processes: a router, ``phalanx agent``, ``phalanx play``).

The live check: a 10 s ``phalanx sim --scans`` recording; robot 2's scans and operator commands
played onto a router by ``phalanx play --robot 2``; a real ``phalanx agent`` for robot 2 with the
recording's own configuration (its seed, clock and gains) runs against them, and its commands,
heard through the router, are the recorded ones to within what a live start can shift (each
live command against the recorded one nearest in world time; docs/ARCHITECTURE.md, "Replay").
The same agent against another robot's scans does not come close, so the check can fail.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from phalanx.runtime.plan import write_agent_configs
from phalanx.sim.replay import load_samples
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import VelocityCommand
from tests.runtime.helpers import PUT_SPACING_S, REPO, spawn, wait_delivering, wait_until

pytestmark = pytest.mark.multiprocess

ROBOT = 2
OTHER = 3
CLOSER = 3.0
"""The live commands are at least this many times closer (median) to the recorded ones than to
robot 3's. Measured: 7e-5 against 3.8e-3 m/s on a quiet machine (50x), 6.8e-4 against 3.4e-3 m/s
at a load of 20 on 2 cores (5x: a starved agent ticks late, so its ticks see other scans)."""
DURATION_S = 10.0
PLAY_TIMEOUT_S = 90.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("play") / "run.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "phalanx", "-q", "sim", "paper_static_calibrated", "--duration", str(DURATION_S)]
        + ["--scans", "--out", str(out), "--no-figures", "--no-progress"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return out


class Heard:
    """Robot K's velocity commands and scans as they arrive, each with its arrival [s; monotonic]."""

    def __init__(self, fleet: str):
        self.cmd = decoder_for_kind("cmd", fleet)
        self.commands: list[tuple[float, VelocityCommand]] = []
        self.scans: list[float] = []
        self.lock = threading.Lock()

    def on_cmd(self, sample) -> None:
        msg = self.cmd.decode(str(sample.key_expr), sample.payload.to_bytes())
        with self.lock:
            if isinstance(msg, VelocityCommand):
                self.commands.append((time.monotonic(), msg))

    def on_scan(self, sample) -> None:
        with self.lock:
            self.scans.append(time.monotonic())


def test_a_live_agent_against_its_played_scans_sends_the_recorded_commands(
    recording, make_run_dir, start_router, open_client, tmp_path
):
    played = load_samples(recording, ROBOT)
    scenario = played.scenario
    assert scenario is not None
    run = make_run_dir(fleet=scenario.fleet, robots=[r.id for r in scenario.robots])
    configs = write_agent_configs(scenario, run.path, [ROBOT])
    start_router(run)
    heard = Heard(scenario.fleet)
    watcher = open_client("recorder", run)
    subs = [
        watcher.declare_subscriber(keys.cmd(scenario.fleet, ROBOT), heard.on_cmd),
        watcher.declare_subscriber(keys.scan(scenario.fleet, ROBOT), heard.on_scan),
    ]
    agent = spawn(
        "agent",
        "--config",
        str(configs[ROBOT]),
        "--credentials",
        str(run.credentials_file(f"agent-{ROBOT}")),
        log_path=tmp_path / "agent.log",
    )
    try:
        assert agent.wait_for_log(f"agent {ROBOT} started", 30), agent.log_text()
        player = spawn(
            "play",
            str(recording),
            "--robot",
            str(ROBOT),
            "--credentials",
            str(run.credentials_file("replay")),
            log_path=tmp_path / "play.log",
        )
        try:
            assert wait_until(lambda: player.popen.poll() is not None, PLAY_TIMEOUT_S), player.log_text()
        finally:
            assert player.stop() == 0, player.log_text()
        assert "play finished" in player.log_text()
    finally:
        agent.stop()
        for s in subs:
            s.undeclare()
    scan_times = [s.at_s for s in played.samples if keys.parse(s.key)[1] == "scan"]
    with heard.lock:
        commands, scans = list(heard.commands), list(heard.scans)
    assert len(scans) == len(scan_times), "every played scan reached the agent's key"
    # the play's world time 0 on this process's monotonic clock, from when the scans arrived
    world_zero = float(np.median(np.asarray(scans) - np.asarray(scan_times)))
    live = [(m - world_zero, c) for m, c in commands if 0.0 <= m - world_zero <= played.commands[-1][0]]
    assert len(live) >= 0.9 * len(played.commands), (len(live), len(played.commands))
    mine = differences(live, played.commands)
    other = differences(live, load_samples(recording, OTHER).commands)  # a control: robot 3's commands
    print(
        f"live vs recorded |dv| [m/s]: median {np.median(mine):.2e} p90 {np.quantile(mine, 0.9):.2e} "
        f"max {mine.max():.2e} (n {len(mine)}); against robot {OTHER}'s: median {np.median(other):.2e}"
    )
    assert CLOSER * np.median(mine) < np.median(other)


def differences(live, recorded) -> np.ndarray:
    """|v_live - v_recorded| [m/s] of each live command against the recorded one nearest in world time."""
    rec_t = np.array([t for t, _ in recorded])
    rec_v = np.array([(c.vx, c.vy) for _, c in recorded])
    out = []
    for t, c in live:
        i = int(np.argmin(np.abs(rec_t - t)))
        out.append(float(np.hypot(rec_v[i, 0] - c.vx, rec_v[i, 1] - c.vy)))
    return np.asarray(out)


def test_the_replay_identity_puts_what_the_table_lets_it_and_nothing_else(router, open_client, run_dir):
    """Through the router: the replay's puts on scan/K, cmd/K and truth arrive; its puts on
    telemetry/K (an agent's own) do not, and it may subscribe nothing (its subscriber hears none
    of the world's scans, which the recorder hears). Each denial beside a key that is allowed."""
    f = run_dir.fleet
    replay, recorder, world = (open_client(u) for u in ("replay", "recorder", "world"))
    heard: list[str] = []
    lock = threading.Lock()

    def keep(sample) -> None:
        with lock:
            heard.append(str(sample.key_expr))

    allowed = [keys.scan(f, 2), keys.cmd(f, 2), keys.truth(f)]
    denied = [keys.telemetry(f, 2)]
    world_scan = keys.scan(f, 1)
    subs = [recorder.declare_subscriber(k, keep) for k in [*allowed, *denied, world_scan]]
    replay_heard: list[str] = []
    spy = replay.declare_subscriber(keys.scan(f, "*"), lambda s: replay_heard.append(str(s.key_expr)))
    try:
        assert wait_delivering(replay, *allowed), "the replay may put scans, commands and truth"
        n = 5
        for _ in range(n):
            for k in allowed + denied:
                replay.put(k, b"x")
            world.put(keys.scan(f, 1), b"x")
            time.sleep(PUT_SPACING_S)  # the router's per-key rate limit, not a wait for an outcome
        assert wait_until(lambda: all(heard.count(k) == n for k in [*allowed, world_scan]), 10), heard
        with lock:
            assert heard.count(denied[0]) == 0, "the replay must not put an agent's telemetry"
        # the world's scans reached the recorder, never the replay (only its own puts, in its session)
        assert world_scan not in replay_heard and set(replay_heard) <= {keys.scan(f, 2)}
    finally:
        spy.undeclare()
        for s in subs:
            s.undeclare()
