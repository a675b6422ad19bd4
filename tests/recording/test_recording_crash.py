"""A recording whose writer crashed is still read, up to its last flush."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from phalanx.recording import McapRecorder, read_recording
from tests.recording import synthetic


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _split(run, t_split: float):
    first = [m for m in run.messages if m[0] < t_split * 1e9]
    rest = [m for m in run.messages if m[0] >= t_split * 1e9]
    return first, rest


def test_crashed_writer_keeps_everything_up_to_the_last_flush(tmp_path):
    run = synthetic.build(scans=False)
    first, rest = _split(run, 8.0)
    path = tmp_path / "crash.mcap"
    f = open(path, "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1e9)
    for ns, key, msg in first:
        rec.write(key, msg, ns)
    rec.flush()
    for ns, key, msg in rest:
        rec.write(key, msg, ns)
    f.close()  # the process dies: no close(), no summary; the chunk in progress is lost

    got = read_recording(path)
    assert not got.complete and not got.truncated
    assert sum(got.message_counts.values()) == len(first)
    assert got.scenario == run.scenario
    assert got.truth.t[-1] == pytest.approx(7.95)
    np.testing.assert_allclose(got.truth.positions, run.positions[: len(got.truth)], atol=1e-6)
    assert got.telemetry[1].t[-1] < 8.0


def test_truncated_tail_is_skipped(tmp_path):
    run = synthetic.build(scans=False)
    first, rest = _split(run, 6.0)
    path = tmp_path / "cut.mcap"
    f = open(path, "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1e9, compression="none")
    for ns, key, msg in first:
        rec.write(key, msg, ns)
    rec.flush()
    size_after_flush = f.tell()
    for ns, key, msg in rest:
        rec.write(key, msg, ns)
    rec.flush()
    f.flush()
    f.truncate(size_after_flush + (f.tell() - size_after_flush) // 2)  # killed in the middle of a chunk write
    f.close()

    got = read_recording(path)
    assert not got.complete and got.truncated
    assert any("truncated" in p for p in got.problems)
    assert sum(got.message_counts.values()) == len(first)
    assert got.truth.t[-1] == pytest.approx(5.95)


def test_flush_interval_bounds_what_a_crash_loses(tmp_path):
    """One truth message per 0.1 s of wall time, flush every 1 s: a crash loses < 1 s of data."""
    clock = FakeClock()
    run = synthetic.build(scans=False)
    truths = [m for m in run.messages if m[1].endswith("/truth")]
    path = tmp_path / "timed.mcap"
    f = open(path, "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1.0, wall_clock=clock)
    for k, (ns, key, msg) in enumerate(truths[:95]):
        clock.now = 0.1 * (k + 1)
        rec.write(key, msg, ns)
    written = 95
    f.close()
    got = read_recording(path)
    assert written - 10 <= len(got.truth) < written
    assert rec.flushes >= 9


def test_flush_every_n_messages(tmp_path):
    run = synthetic.build(scans=False)
    path = tmp_path / "counted.mcap"
    f = open(path, "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1e9, flush_every=50)
    for ns, key, msg in run.messages[:120]:
        rec.write(key, msg, ns)
    f.close()
    got = read_recording(path)
    assert sum(got.message_counts.values()) == 100


def test_finished_file_after_crash_free_run_has_summary(tmp_path):
    run = synthetic.build(scans=False)
    path = tmp_path / "ok.mcap"
    synthetic.record(path, run, flush_interval_s=1e-9)  # a chunk per message: still a valid indexed file
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == len(run.messages)
    got = read_recording(path)
    assert got.complete and sum(got.message_counts.values()) == len(run.messages)
