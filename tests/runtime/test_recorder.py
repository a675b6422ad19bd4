"""The recorder: real router, real publishers with their own credentials, MCAP read back."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from phalanx.recording import read_messages
from phalanx.runtime.recorder import Recorder, run_recorder
from phalanx.wire import codec, keys
from phalanx.wire.messages import (
    OperatorCommand,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    VelocityCommand,
    WorldMeta,
    pack_f32,
)
from tests.runtime.helpers import KeyPacer, spawn, wait_matched, wait_until

pytestmark = pytest.mark.multiprocess

SENT_WHILE_STUCK = 50
"""Scans put while the recorder's writer is stuck: five times what its ring (10) keeps."""


def fleet_traffic(fleet: str, rounds: int = 3) -> list[tuple[str, str, object]]:
    """(user, key, message) for a few messages of every type, each sent by its rightful owner."""
    z2 = pack_f32(np.zeros(2))
    out = []
    for i in range(rounds):
        out += [
            (
                "world",
                keys.scan(fleet, 1),
                Scan(
                    robot=1,
                    seq=i,
                    stamp=0.2 * i,
                    angle_min=0.0,
                    angle_increment=0.1,
                    sweep_period=0.2,
                    ranges=pack_f32(np.full(8, 1.25)),
                ),
            ),
            (
                "world",
                keys.scan(fleet, 2),
                RangeBearing(robot=2, seq=i, stamp=0.2 * i, neighbors=[1, 3], ranges=z2, bearings=z2),
            ),
            (
                "world",
                keys.truth(fleet),
                Truth(
                    stamp=0.2 * i,
                    positions=pack_f32(np.zeros(6)),
                    headings=pack_f32(np.zeros(3)),
                    velocities=pack_f32(np.zeros(6)),
                ),
            ),
            ("world", keys.world_meta(fleet), WorldMeta(fleet=fleet, stamp=0.0, sensor="lidar", scenario_json="{}")),
            (
                "operator",
                keys.op(fleet, 1),
                OperatorCommand(
                    robot=1, seq=i, neighbors=[2, 3], sigma_translation=z2, sigma_rotation=z2, sigma_scaling=z2
                ),
            ),
            ("agent-1", keys.cmd(fleet, 1), VelocityCommand(robot=1, seq=i, stamp=100.0 + i, vx=0.1, vy=0.0)),
            (
                "agent-2",
                keys.telemetry(fleet, 2),
                Telemetry(
                    robot=2,
                    seq=i,
                    stamp=7.0 + i,
                    tick_period=0.2,
                    compute_time=0.001,
                    scan_seq=i,
                    scan_age=0.01,
                    neighbors=[1, 3],
                    ranges=z2,
                    bearings=z2,
                    errors=z2,
                    muhat=z2,
                    estimates=[True, False],
                    tracked=[True, True],
                    scale=1.0,
                    vx=0.0,
                    vy=0.0,
                ),
            ),
        ]
    return out


def publish_traffic(open_client, fleet: str, traffic, bad: int = 0) -> None:
    """Publish ``traffic`` with declared publishers, each as its own user; ``bad`` junk telemetry."""
    sessions: dict[str, object] = {}
    pubs: dict[str, object] = {}
    for user, key, _ in traffic:
        if user not in sessions:  # one session per identity: the router refuses a second while the first lives
            sessions[user] = open_client(user)
        if key not in pubs:
            # blocking, not dropping, under congestion: the test counts every sample
            pubs[key] = sessions[user].declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matched(*pubs.values()), "the recorder's subscriptions never reached the publishers"
    pace = KeyPacer()
    for _, key, msg in traffic:
        pace(key)
        pubs[key].put(codec.encode(msg))
    for _ in range(bad):
        pace(keys.telemetry(fleet, 2))
        pubs[keys.telemetry(fleet, 2)].put(b"\xc1 junk")


def wait_for_messages(path, n: int, timeout_s: float = 30.0) -> bool:
    """Wait (bounded) until the file being written holds ``n`` messages (it is flushed about once a
    second; its world/meta carries no scenario, so it is read as raw messages)."""

    def holds() -> bool:
        try:
            return len(read_messages(path).messages) >= n
        except Exception:  # noqa: BLE001 - a file being written may not parse yet: poll again
            return False

    return wait_until(holds, timeout_s, interval_s=0.2)


def _expected(traffic) -> list[tuple[str, object]]:
    return sorted(((key, msg) for _, key, msg in traffic), key=repr)


def test_recorder_process_finishes_its_file_on_sigterm(router, open_client, tmp_path):
    run, fleet = router.run_dir, router.run_dir.fleet
    out = tmp_path / "run.mcap"
    proc = spawn(
        "record",
        "--credentials",
        str(run.credentials_file("recorder")),
        "--out",
        str(out),
        log_path=tmp_path / "recorder.log",
    )
    try:
        assert proc.wait_for_log("recorder writing", 15), proc.log_text()
        traffic = fleet_traffic(fleet)
        publish_traffic(open_client, fleet, traffic, bad=2)
        assert wait_for_messages(out, len(traffic)), "the recorder's file never held the traffic"
    finally:
        code = proc.stop(signal.SIGTERM)
    log = proc.log_text()
    assert code == 0, log
    n = len(traffic)
    assert f"recorder stopped received={n + 2} written={n} dropped=2 overflow=0" in log, log
    rec = read_messages(out)
    assert rec.complete and not rec.truncated and rec.problems == []
    assert sorted(((m.topic, m.message) for m in rec.messages), key=repr) == _expected(traffic)
    assert all(abs(m.log_time_ns - time.time_ns()) < 120e9 for m in rec.messages)  # wall time at receipt


def test_recorder_in_process_with_stop_event(router, open_client, tmp_path):
    run, fleet = router.run_dir, router.run_dir.fleet
    out = tmp_path / "inproc.mcap"
    stop = threading.Event()
    result = {}
    thread = threading.Thread(
        target=lambda: result.update(stats=run_recorder(run.credentials_file("recorder"), out, stop=stop))
    )
    thread.start()
    try:
        traffic = fleet_traffic(fleet, rounds=2)
        publish_traffic(open_client, fleet, traffic)  # once the recorder's subscriptions match
        assert wait_for_messages(out, len(traffic)), "the recorder's file never held the traffic"
    finally:
        stop.set()
        thread.join(15)
    assert not thread.is_alive()
    assert result["stats"].written == len(traffic)
    assert sorted(((m.topic, m.message) for m in read_messages(out).messages), key=repr) == _expected(traffic)


def test_recorder_crash_loses_at_most_about_a_second(router, open_client, tmp_path):
    run, fleet = router.run_dir, router.run_dir.fleet
    out = tmp_path / "crash.mcap"
    proc = spawn(
        "record",
        "--credentials",
        str(run.credentials_file("recorder")),
        "--out",
        str(out),
        log_path=tmp_path / "recorder.log",
    )
    try:
        assert proc.wait_for_log("recorder writing", 15), proc.log_text()
        traffic = fleet_traffic(fleet, rounds=2)
        publish_traffic(open_client, fleet, traffic)
        assert wait_for_messages(out, len(traffic)), "the recorder never flushed the traffic"
    finally:
        proc.stop(signal.SIGKILL)
    rec = read_messages(out)
    assert not rec.complete
    assert len(rec.messages) == len(traffic)


class SlowWriter:
    """A stand-in MCAP writer that blocks until released."""

    def __init__(self, path, fleet):
        self.release = threading.Event()
        self.written: list[tuple[str, object]] = []
        self.flushes = 0
        self.closed = False

    def write(self, key, msg, log_time_ns):
        self.release.wait(10)
        self.written.append((key, msg))
        return True

    def flush(self):
        self.flushes += 1

    def close(self):
        self.closed = True


def test_a_stalled_writer_never_stalls_zenoh(router, open_client, tmp_path):
    fleet = router.run_dir.fleet
    writers = []
    recorder_session = open_client("recorder")
    agent, world = open_client("agent-1"), open_client("world")
    got = []
    agent.declare_subscriber(keys.scan(fleet, 1), lambda s: got.append(1))
    rec = Recorder(
        recorder_session,
        fleet,
        tmp_path / "x.mcap",
        queue_size=10,
        writer_factory=lambda p, f: writers.append(SlowWriter(p, f)) or writers[-1],
    )
    rec.start()
    try:
        msg = Scan(
            robot=1, seq=0, stamp=0.0, angle_min=0.0, angle_increment=0.1, sweep_period=0.2, ranges=pack_f32([1.0])
        )
        pub = world.declare_publisher(keys.scan(fleet, 1))
        probes = 0

        def recorder_took_one() -> bool:  # its writer is then stuck on that first message
            nonlocal probes
            probes += 1
            pub.put(codec.encode(msg))
            return wait_until(lambda: rec.stats.received > 0, 0.2)

        assert wait_until(recorder_took_one, 20.0), "the recorder never received a sample"
        pace = KeyPacer()
        for _ in range(SENT_WHILE_STUCK):
            pace(keys.scan(fleet, 1))
            pub.put(codec.encode(msg))
        # The agent gets everything although the recorder's writer is stuck on the first message.
        assert wait_until(lambda: len(got) == probes + SENT_WHILE_STUCK, 20.0), (len(got), probes)
        writers[0].release.set()  # unstuck, it takes what its ring kept: the newest 10
        assert wait_until(lambda: rec.stats.received >= 11, 20.0), rec.stats
    finally:
        writers[0].release.set()
        stats = rec.stop()
    assert writers[0].closed
    # the newest 10 its ring (queue_size=10) kept, and the one it was stuck on if it had taken one
    assert stats.received == len(writers[0].written) == stats.written
    assert 10 <= stats.written <= 11
