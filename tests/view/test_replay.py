"""Replay without a browser: a recording (whole, or torn by a crash) played into the page's state."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.errors import InputError
from phalanx.recording import read_recording
from phalanx.recording.stream import RecordingStream
from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep
from phalanx.view.replay import Replay


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run.mcap"
    run_lockstep(load_scenario(default_scenario_path(), ['sensor="ideal"']), 4.0, out)
    return out


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_replay_plays_at_speed_seeks_and_ends_on_the_last_truth(recording):
    clock = Clock()
    r = Replay(recording, clock=clock).open()
    assert r.indexed and r.duration == pytest.approx(4.0, abs=0.01)
    assert r.setup()["mode"] == "replay" and r.setup()["robots"] == [1, 2, 3, 4]
    r.post("replay", {"action": "speed", "value": 2.0})
    r.post("replay", {"action": "play"})
    clock.t = 1.0
    r.step()
    assert r.t == pytest.approx(2.0) and r.frame()["t"] == pytest.approx(2.0, abs=0.06)
    r.post("replay", {"action": "seek", "value": 0.5})
    assert r.frame()["t"] == pytest.approx(0.5, abs=0.06)
    clock.t = 10.0
    r.step()
    f = r.frame()
    assert f["replay"]["ended"] and not f["replay"]["playing"]
    truth = read_recording(recording).truth
    shown = np.array([[x["x"], x["y"]] for x in f["robots"]])
    np.testing.assert_allclose(shown, truth.positions[-1], atol=1e-4)
    with pytest.raises(InputError, match="speed"):
        r.post("replay", {"action": "speed", "value": 3})
    with pytest.raises(InputError, match="cannot command"):
        r.post("drive", {"x": 1})
    r.close()


def test_a_crashed_recording_without_index_replays_from_memory(recording, tmp_path):
    data = recording.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: int(len(data) * 0.7)])
    s = RecordingStream(torn)
    assert not s.indexed
    msgs = list(s.messages())
    assert msgs and all(a[0] <= b[0] for a, b in zip(msgs, msgs[1:]))
    s.close()
    clock = Clock()
    r = Replay(torn, clock=clock).open()
    r.post("replay", {"action": "play"})
    clock.t = 100.0
    r.step()
    assert r.frame()["replay"]["ended"] and len(r.frame()["robots"]) == 4
    r.close()
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(InputError, match="not an MCAP file"):
        Replay(tmp_path / "junk.mcap")
