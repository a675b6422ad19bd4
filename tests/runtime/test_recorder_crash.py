"""Crashes: ``kill -9`` of a real recorder process and of a real ``phalanx sim``.

Each loses at most about a second (the writers flush a chunk about once a second), ``phalanx
recover`` turns the crashed file into one the official ``mcap`` reader opens with
``make_reader``, and a restarted recorder writes the next segment, read back as one recording.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from phalanx.recording import read_recording
from phalanx.runtime.transport import publisher_priority
from phalanx.wire import codec, keys
from phalanx.wire.messages import Truth, WorldMeta, pack_f32
from tests.runtime.helpers import REPO, Process, child_env, wait_matched, wait_until

pytestmark = pytest.mark.multiprocess

TRUTH_HZ = 20.0


def phalanx(*args: str) -> list[str]:
    return [sys.executable, "-m", "phalanx", *args]


def official_read(path: Path, topics_under: str = "phalanx/") -> tuple[int, int]:
    """(Phalanx messages iterated, Phalanx messages in the summary's statistics) through
    ``make_reader``; the recording's Foxglove channels (``/phalanx/...``) are not counted."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        n = sum(1 for _, channel, _ in reader.iter_messages() if channel.topic.startswith(topics_under))
        summary = reader.get_summary()
    ids = {cid for cid, ch in summary.channels.items() if ch.topic.startswith(topics_under)}
    return n, sum(k for cid, k in summary.statistics.channel_message_counts.items() if cid in ids)


def recover(src: Path, dst: Path) -> str:
    res = subprocess.run(
        phalanx("recover", str(src), str(dst)), cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


class World:
    """Truth at 20 Hz and world/meta, published as the world does (its priorities)."""

    def __init__(self, session, fleet: str):
        self.fleet = fleet
        self.truth = session.declare_publisher(keys.truth(fleet), priority=publisher_priority(keys.truth(fleet)))
        self.meta = session.declare_publisher(
            keys.world_meta(fleet), priority=publisher_priority(keys.world_meta(fleet))
        )
        self.k = 0

    def publish_for(self, seconds: float) -> None:
        z = pack_f32(np.zeros(6))
        start = time.monotonic()
        n = 0
        self.meta.put(
            codec.encode(WorldMeta(fleet=self.fleet, stamp=self.k / TRUTH_HZ, sensor="lidar", scenario_json="{}"))
        )
        while time.monotonic() - start < seconds:
            self.truth.put(
                codec.encode(Truth(stamp=self.k / TRUTH_HZ, positions=z, headings=pack_f32(np.zeros(3)), velocities=z))
            )
            self.k += 1
            n += 1
            time.sleep(max(0.0, start + n / TRUTH_HZ - time.monotonic()))


def test_recorder_kill9_loses_about_a_second_recover_and_next_segment(router, open_client, tmp_path):
    run, fleet = router.run_dir, router.run_dir.fleet
    out = tmp_path / "run.mcap"
    argv = phalanx("record", "--credentials", str(run.credentials_file("recorder")), "--out", str(out))
    first = Process(argv, tmp_path / "recorder-1.log")
    try:
        assert first.wait_for_log("recorder writing", 20), first.log_text()
        world = World(open_client("world"), fleet)
        assert wait_matched(world.truth, world.meta), "the recorder's subscriptions never reached the world"
        world.publish_for(4.0)
        sent_first = world.k
    finally:
        first.stop(signal.SIGKILL)

    # the regression: the official reader fails on the crashed file at once
    with pytest.raises(McapError):
        official_read(out)
    crashed = read_recording(out)
    assert not crashed.complete
    lost = sent_first - len(crashed.truth)
    print(
        f"recorder kill -9: {len(crashed.truth)} of {sent_first} truth samples on disk, {lost} lost "
        f"({lost / TRUTH_HZ:.2f} s)"
    )
    assert 0 <= lost <= 1.5 * TRUTH_HZ, f"lost {lost} samples ({lost / TRUTH_HZ:.2f} s)"

    fixed = tmp_path / "fixed.mcap"
    assert "recovered" in recover(out, fixed)
    n, stats = official_read(fixed)
    assert n == stats == len(crashed.truth) + len(crashed.metas)

    # restarted: the next segment, and the two read as one
    second = Process(argv, tmp_path / "recorder-2.log")
    try:
        assert second.wait_for_log("recorder writing", 20), second.log_text()
        assert "run.001.mcap" in second.log_text()
        assert wait_matched(world.truth, world.meta), "the restarted recorder's subscriptions never reached the world"
        world.publish_for(2.0)
    finally:
        code = second.stop(signal.SIGTERM)
    assert code == 0, second.log_text()
    assert sorted(p.name for p in tmp_path.glob("run*.mcap")) == ["run.001.mcap", "run.mcap"]
    both = read_recording(out)
    second_only = read_recording(tmp_path / "run.001.mcap")
    assert second_only.complete and len(second_only.truth) >= 0.9 * 2.0 * TRUTH_HZ
    assert both.segments == [out, tmp_path / "run.001.mcap"] and not both.complete
    assert len(both.truth) == len(crashed.truth) + len(second_only.truth)
    assert np.all(np.diff(both.truth.t) > 0)


def test_sim_kill9_loses_about_a_second_and_recovers(tmp_path):
    """``kill -9`` of the simulator *and* its recording process (its process group: a lost
    machine, the OOM killer). Killing the simulator alone leaves a finished file
    (tests/sim/test_recorder_process.py)."""
    out = tmp_path / "sim.mcap"
    proc = Process(
        phalanx(
            "sim",
            str(REPO / "examples" / "paper_static_calibrated.toml"),
            "--duration",
            "100000",
            "--out",
            str(out),
            "--no-progress",
            "--no-figures",
        ),
        tmp_path / "sim.log",
    )
    changes: list[float] = []
    try:
        last = -1

        def grew() -> bool:
            nonlocal last
            size = out.stat().st_size if out.exists() else -1
            if size != last:
                last = size
                changes.append(time.monotonic())
            return len(changes) >= 5

        assert wait_until(grew, 60.0, interval_s=0.05), proc.log_text()
    finally:
        os.killpg(proc.popen.pid, signal.SIGKILL)  # its own session: the simulator and its recording process
        proc.stop(signal.SIGKILL)
    gaps = np.diff(changes[1:])  # after the file was created
    print(f"sim file grew every {np.round(gaps, 2).tolist()} s")
    assert gaps.max() < 2.5, gaps  # a chunk about every second of wall time (slack for a loaded machine)

    assert out.stat().st_size > 10_000
    with pytest.raises(McapError):
        official_read(out)
    fixed = tmp_path / "fixed.mcap"
    recover(out, fixed)
    n, stats = official_read(fixed)
    crashed = read_recording(out)
    assert n == stats == sum(crashed.message_counts.values()) > 0
    rec = read_recording(fixed)
    assert rec.complete and rec.scenario is not None and rec.scenario.n == 4
    assert len(rec.truth) > 100 and rec.truth.t[-1] > 5.0
    assert set(rec.telemetry) == {1, 2, 3, 4}
