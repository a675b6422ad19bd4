"""One robot re-run against its recorded inputs (``phalanx play --robot K --lockstep``): the same
agent, seed and clock, fed the recorded scans and operator commands at their recorded world
times, sends the recorded commands; another seed does not. And the player's own timing."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import msgspec
import pytest

from phalanx.cli import main
from phalanx.clock import SimClock, SimTimebase
from phalanx.errors import InputError
from phalanx.loop import run_loops
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep
from phalanx.sim.replay import RecordingPlayer, Sample, load_samples, played_kinds, rerun_agent
from phalanx.wire import keys

DURATION_S = 6.0


def record(tmp_path: Path, name: str, sets: list[str], scans: bool = True) -> Path:
    out = tmp_path / f"{name}.mcap"
    run_lockstep(load_scenario(name, sets), DURATION_S, out, include_scans=scans)
    return out


@pytest.fixture(scope="module")
def motion(tmp_path_factory) -> Path:
    """The office scenario moving (its script) with a bias on every robot: commands of all kinds."""
    return record(tmp_path_factory.mktemp("replay"), "paper_office_motion", [])


@pytest.fixture(scope="module")
def static(tmp_path_factory) -> Path:
    return record(tmp_path_factory.mktemp("replay"), "paper_static_calibrated", [])


@pytest.mark.parametrize("robot", [1, 2, 3, 4])
def test_each_robot_rerun_against_its_recorded_scans_sends_the_recorded_commands(motion, robot):
    played = load_samples(motion, robot)
    match, rerun = rerun_agent(played, robot)
    assert match.recorded >= DURATION_S * 5 - 2  # 5 Hz, from its first tick
    assert match.all_equal, match
    assert any(abs(c.vx) + abs(c.vy) > 1e-3 for c in rerun)  # it moves: a command worth comparing


def test_another_seed_of_the_same_robot_does_not(static):
    played = load_samples(static, 2)
    assert played.scenario is not None
    played.scenario = msgspec.structs.replace(played.scenario, seed=played.scenario.seed + 1)
    match, _ = rerun_agent(played, 2)
    assert not match.all_equal and match.max_diff_m_s > 1e-5


def test_robot_k_s_replay_is_its_inputs_and_the_fleets_context(static):
    played = load_samples(static, 2)
    kinds = {(keys.parse(s.key)[1], keys.parse(s.key)[2]) for s in played.samples}
    assert kinds == {("scan", 2), ("op", 2), ("world/meta", None), ("world/shape", None)}
    everything = {keys.parse(s.key)[1] for s in load_samples(static).samples}
    assert everything == played_kinds(None) and "telemetry" not in everything
    assert [s.at_s for s in played.samples] == sorted(s.at_s for s in played.samples)


def test_a_recording_without_scans_cannot_rerun_a_robot(tmp_path):
    path = record(tmp_path, "paper_static_calibrated", [], scans=False)
    with pytest.raises(InputError, match="holds no scans of robot 2; record them with `phalanx sim --scans`"):
        load_samples(path, 2)


def test_the_player_publishes_each_sample_at_its_time_over_the_rate():
    timebase, bus, heard = SimTimebase(), InMemoryBus(), []
    bus.subscribe("a/**", lambda key, payload: heard.append((timebase.now(), payload)))
    samples = [Sample("a/x", t, bytes([i])) for i, t in enumerate([0.0, 0.5, 0.5, 2.0])]
    player = RecordingPlayer(samples, bus, SimClock(timebase), rate=4.0, start_s=10.0, origin_s=0.0)
    timebase.t = 10.0
    run_loops([player], timebase)
    assert heard == [(10.0, b"\x00"), (10.125, b"\x01"), (10.125, b"\x02"), (10.5, b"\x03")]
    assert player.done and player.next_wake() == math.inf
    with pytest.raises(InputError, match="--rate 0.0"):
        RecordingPlayer(samples, bus, SimClock(timebase), rate=0.0)


def _cli(argv, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["phalanx", *argv])
    with pytest.raises(SystemExit) as done:
        main()
    out = capsys.readouterr()
    return int(done.value.code or 0), out.out, out.err


def test_play_lockstep_on_the_command_line(static, monkeypatch, capsys):
    code, out, err = _cli(["play", str(static), "--robot", "3", "--lockstep"], monkeypatch, capsys)
    assert code == 0, err
    assert "robot 3: 31 commands recorded, 31 re-run, 31 equal" in out


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--lockstep"], "--lockstep re-runs one robot; give it with --robot K"),
        (["--robot", "7", "--lockstep"], "--robot 7: recording"),
        ([], "--credentials is required: the replay's, <run dir>/credentials/replay.json"),
    ],
)
def test_play_mistakes_end_in_one_line(static, argv, says, monkeypatch, capsys):
    monkeypatch.delenv("PHALANX_CREDENTIALS", raising=False)
    code, _, err = _cli(["play", str(static), *argv], monkeypatch, capsys)
    assert code == 2 and says in err and "Traceback" not in err
