"""``phalanx info``: a recording's channels, counts, rates, span, segments and recovery, checked
against the official ``mcap`` reader's own reading of the same file."""

from __future__ import annotations

import json
from collections import defaultdict

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.recording.info import recording_info
from phalanx.recording.recover import recover
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("info") / "run.mcap"
    run_lockstep(load_scenario(None, ['sensor="ideal"']), 3.0, out, include_scans=True)
    return out


def _official(path):
    """Per topic: (count, first log time, last log time) as the mcap package reads them."""
    seen: dict[str, list[int]] = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            seen[channel.topic].append(message.log_time)
    return {t: (len(v), min(v), max(v)) for t, v in seen.items()}


def test_counts_span_and_rates_match_the_official_reader(recording):
    info = recording_info(recording)
    official = _official(recording)
    assert {c.topic: (c.messages, c.first_ns, c.last_ns) for c in info.channels} == official
    assert info.messages == sum(n for n, _, _ in official.values())
    assert info.start_ns == min(a for _, a, _ in official.values())
    assert info.end_ns == max(b for _, _, b in official.values())
    truth = next(c for c in info.channels if c.topic.endswith("/truth"))
    n, first, last = official[truth.topic]
    assert truth.rate_hz == pytest.approx((n - 1) / ((last - first) / 1e9))
    assert 19 < truth.rate_hz < 21  # the scenario's 20 Hz truth
    assert any(c.topic.endswith("/scan/1") for c in info.channels)
    assert [s.complete for s in info.segments] == [True] and info.recovered is None


def test_a_crashed_file_and_its_recovery_say_what_was_lost(recording, tmp_path):
    data = recording.read_bytes()
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(data[: len(data) * 2 // 3])  # a writer killed two thirds of the way
    torn = recording_info(crashed)
    assert not torn.segments[0].complete and torn.segments[0].truncated
    lost = torn.segments[0].skipped_bytes
    assert 0 < lost < len(data)
    fixed = tmp_path / "fixed.mcap"
    recover(crashed, fixed)
    info = recording_info(fixed)
    assert info.recovered == {
        "from": "crashed.mcap",
        "writer_finished": "false",
        "torn_tail_bytes": str(lost),
        "messages": str(torn.messages),
    }
    assert info.messages == torn.messages and info.segments[0].complete
    assert any("recovered:  from crashed.mcap" in line and f"{lost} bytes" in line for line in info.lines())


def test_the_verb_prints_the_table_and_json(recording, tmp_path):
    runner = CliRunner()
    text = runner.invoke(app, ["info", str(recording)])
    assert text.exit_code == 0, text.output
    assert "state:      complete" in text.output and "phalanx/paper/truth" in text.output
    as_json = runner.invoke(app, ["info", str(recording), "--json"])
    assert json.loads(as_json.stdout) == json.loads(json.dumps(recording_info(recording).to_json()))
    assert runner.invoke(app, ["info", str(tmp_path)]).exit_code == 2


def test_report_on_a_recovered_file_says_recovered_and_what_was_lost(recording, tmp_path):
    data = recording.read_bytes()
    crashed, fixed = tmp_path / "crashed.mcap", tmp_path / "fixed.mcap"
    crashed.write_bytes(data[: len(data) * 2 // 3])
    lost = recording_info(crashed).segments[0].skipped_bytes
    recover(crashed, fixed)
    text = CliRunner().invoke(app, ["report", str(fixed)])
    assert text.exit_code == 0, text.output
    first = text.output.splitlines()[0]
    assert "(complete)" not in first
    assert (
        f"recovered from crashed.mcap after its writer crashed: {recording_info(crashed).messages} messages kept, "
        in first
    )
    assert f"a torn tail of {lost} bytes lost" in first
    as_json = CliRunner().invoke(app, ["report", str(fixed), "--json"])
    report = json.loads(as_json.output)
    assert report["complete"] is True and report["recovered"]["torn_tail_bytes"] == str(lost)
    plain = json.loads(CliRunner().invoke(app, ["report", str(recording), "--json"]).output)
    assert plain["recovered"] is None
    assert "(complete)" in CliRunner().invoke(app, ["report", str(recording)]).output.splitlines()[0]
