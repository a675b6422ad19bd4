"""Durable recordings: recovering crashed files for the official reader, segments read as one,
streaming reads with bounded memory per key."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from typer.testing import CliRunner

from phalanx.analysis.report import compute_report, report_to_json
from phalanx.cli import app
from phalanx.errors import InputError
from phalanx.recording import McapRecorder, read_recording, stream_messages
from phalanx.recording.recover import recover
from phalanx.recording.segments import next_segment, segment_path, segments
from phalanx.wire import keys
from phalanx.wire.messages import OperatorCommand, pack_f32
from tests.recording import synthetic


def _crashed(path, messages, *, torn: bool = False):
    """Write ``messages``, flush, then die (no close): optionally in the middle of a chunk write."""
    f = open(path, "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1e9, compression="none")
    cut = len(messages) * 3 // 4
    for ns, key, msg in messages[:cut]:
        rec.write(key, msg, ns)
    rec.flush()
    size = f.tell()
    for ns, key, msg in messages[cut:]:
        rec.write(key, msg, ns)
    if torn:
        rec.flush()
        f.flush()
        f.truncate(size + (f.tell() - size) // 2)
    f.close()
    return messages[:cut]


def _official(path):
    """Every message through the official reader (a seeking reader on a file), and its summary."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages()]
        return got, reader.get_summary()


@pytest.mark.parametrize("torn", [False, True])
def test_recover_makes_a_crashed_file_open_in_the_official_reader(tmp_path, torn):
    run = synthetic.build(scans=True)
    crashed = tmp_path / "crashed.mcap"
    kept = _crashed(crashed, run.messages, torn=torn)
    with pytest.raises(McapError):  # the regression: no footer, the seeking reader fails at once
        _official(crashed)

    result = recover(crashed, tmp_path / "fixed.mcap")
    assert result.messages == len(kept) and not result.complete and result.truncated == torn
    got, summary = _official(tmp_path / "fixed.mcap")
    assert summary is not None and summary.statistics.message_count == len(kept)
    assert len(summary.chunk_indexes) >= 1
    assert [(t, ns) for t, ns, _ in got] == [(key, ns) for ns, key, _ in sorted(kept, key=lambda m: m[0])]
    # the same bytes, and the same arrays as reading the crashed file directly
    a, b = read_recording(crashed, include_scans=True), read_recording(tmp_path / "fixed.mcap", include_scans=True)
    assert b.complete and not b.truncated and b.message_counts == a.message_counts
    np.testing.assert_array_equal(a.truth.positions, b.truth.positions)
    np.testing.assert_array_equal(a.telemetry[2].muhat, b.telemetry[2].muhat, strict=True)
    assert b.scenario == run.scenario and b.fleet == "paper"


def test_recover_refuses_to_overwrite(tmp_path):
    run = synthetic.build(scans=False)
    src = tmp_path / "a.mcap"
    _crashed(src, run.messages)
    (tmp_path / "b.mcap").write_bytes(b"x")
    with pytest.raises(InputError, match="already exists"):
        recover(src, tmp_path / "b.mcap")
    with pytest.raises(InputError, match="not over itself"):
        recover(src, src, force=True)
    assert recover(src, tmp_path / "b.mcap", force=True).messages > 0
    with pytest.raises(InputError, match="does not exist"):
        recover(tmp_path / "missing.mcap", tmp_path / "c.mcap")


def test_recover_command_line(tmp_path):
    run = synthetic.build(scans=False)
    src = tmp_path / "crashed.mcap"
    kept = _crashed(src, run.messages, torn=True)
    runner = CliRunner()
    res = runner.invoke(app, ["recover", str(src), str(tmp_path / "fixed.mcap")])
    assert res.exit_code == 0, res.output
    assert f"{len(kept)} messages" in res.output and "torn tail skipped" in res.output
    res = runner.invoke(app, ["recover", str(src), str(tmp_path / "fixed.mcap")])
    assert res.exit_code == 2 and "already exists" in res.output
    res = runner.invoke(app, ["recover", str(tmp_path / "nope.mcap"), str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "does not exist" in res.output and "Traceback" not in res.output


def test_segment_names(tmp_path):
    first = tmp_path / "run.mcap"
    assert next_segment(first) == first
    first.write_bytes(b"")
    assert next_segment(first) == tmp_path / "run.001.mcap"
    segment_path(first, 1).write_bytes(b"")
    segment_path(first, 3).write_bytes(b"")
    (tmp_path / "other.001.mcap").write_bytes(b"")
    assert next_segment(first) == tmp_path / "run.002.mcap"
    assert segments(first) == [first, tmp_path / "run.001.mcap", tmp_path / "run.003.mcap"]
    assert segments(tmp_path / "run.003.mcap") == [tmp_path / "run.003.mcap"]


def test_report_reads_a_runs_segments_as_one(tmp_path):
    """A recorder killed after 40 % of the run, restarted into the next segment, killed again
    with a torn tail, restarted, finished: the report equals the one-file report of the same data."""
    run = synthetic.build(scans=False)
    msgs = run.messages
    n = len(msgs)
    one = tmp_path / "one" / "run.mcap"
    one.parent.mkdir()
    parts = [msgs[: int(0.4 * n)], msgs[int(0.4 * n) : int(0.7 * n)], msgs[int(0.7 * n) :]]

    d = tmp_path / "segs"
    d.mkdir()
    first = d / "run.mcap"
    seg0 = parts[0]  # crashed cleanly after its last flush
    f = open(next_segment(first), "wb")
    rec = McapRecorder(f, "paper", flush_interval_s=1e9)
    for ns, key, msg in seg0:
        rec.write(key, msg, ns)
    rec.flush()
    f.close()
    kept1 = _crashed(next_segment(first), parts[1], torn=True)  # run.001.mcap, torn
    with McapRecorder(next_segment(first), "paper") as rec:  # run.002.mcap, finished
        for ns, key, msg in parts[2]:
            rec.write(key, msg, ns)
    assert sorted(p.name for p in d.iterdir()) == ["run.001.mcap", "run.002.mcap", "run.mcap"]

    with McapRecorder(one, "paper") as rec:  # the same messages in one finished file
        for ns, key, msg in [*seg0, *kept1, *parts[2]]:
            rec.write(key, msg, ns)

    a, b = read_recording(one), read_recording(first)
    assert b.segments == [first, d / "run.001.mcap", d / "run.002.mcap"]
    assert not b.complete and b.truncated and any(p.startswith("run.001.mcap: ") for p in b.problems)
    assert a.message_counts == b.message_counts
    np.testing.assert_array_equal(a.truth.t, b.truth.t)
    ra, rb = json.loads(report_to_json(compute_report(a))), json.loads(report_to_json(compute_report(b)))
    for k in ("complete", "truncated", "path", "recording"):
        ra.pop(k, None), rb.pop(k, None)
    assert ra == rb

    res = CliRunner().invoke(app, ["report", str(first), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output[res.output.index("{") :])["duration_s"] == pytest.approx(ra["duration_s"])


def test_read_recording_caps_each_key_and_decimates_uniformly(tmp_path):
    """A flood of 20 000 op/2 messages is kept as at most max_per_key, evenly spread; truth whole."""
    run = synthetic.build(scans=False)
    path = tmp_path / "flood.mcap"
    z = pack_f32(np.zeros(3))
    t0, t1 = run.messages[0][0], run.messages[-1][0]
    flood = [
        (
            int(t0 + (t1 - t0) * i / 20_000),
            keys.op("paper", 2),
            OperatorCommand(
                robot=2, seq=i + 1, neighbors=[1, 3, 4], sigma_translation=z, sigma_rotation=z, sigma_scaling=z
            ),
        )
        for i in range(20_000)
    ]
    with McapRecorder(path, "paper") as rec:
        for ns, key, msg in sorted([*run.messages, *flood], key=lambda m: m[0]):
            rec.write(key, msg, ns)
    full = read_recording(path)
    capped = read_recording(path, max_per_key=1000)
    key = keys.op("paper", 2)
    assert capped.message_counts[key] == full.message_counts[key] == 20_000
    assert 500 <= len(capped.operator[2]) < 1000
    stride = capped.decimated[key]
    assert stride == 32 and set(capped.decimated) == {key}
    np.testing.assert_array_equal(capped.operator[2].log_time_ns, full.operator[2].log_time_ns[::stride])
    np.testing.assert_array_equal(capped.truth.positions, full.truth.positions)  # under the cap: whole
    assert len(capped.telemetry[1]) == len(full.telemetry[1])
    with pytest.raises(InputError, match="max_per_key"):
        read_recording(path, max_per_key=1)


def test_stream_messages_reads_every_segment_in_file_order(tmp_path):
    run = synthetic.build(scans=False)
    first = tmp_path / "run.mcap"
    half = len(run.messages) // 2
    for part in (run.messages[:half], run.messages[half:]):
        with McapRecorder(next_segment(first), "paper") as rec:
            for ns, key, msg in part:
                rec.write(key, msg, ns)
    got = [(m.topic, m.log_time_ns, m.message) for m in stream_messages(first)]
    assert got == [(key, ns, msg) for ns, key, msg in run.messages]
