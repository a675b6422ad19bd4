"""The network model under ``phalanx up``: the delay map's inside point (scan delay 0.2 s at the
paper's gain) holds live as in the simulator, and the agents' own processes apply the model
(telemetry lost at the rate asked, counted from the ticks' sequence numbers)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from phalanx import api
from phalanx.recording import stream_messages
from phalanx.wire.messages import Telemetry
from tests.runtime.helpers import REPO, Process, free_port, wait_until

pytestmark = pytest.mark.multiprocess

SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
INSIDE = {
    "sensor": "ideal",
    "gains.kappa": 1.0,
    "network.scan.delay_s": 0.2,
    "network.telemetry.loss": 0.3,
}
DURATION_S = 30.0
BOUND_S = 40.0 + DURATION_S + 45.0
"""Start on a loaded 2-core machine, the run, the staged stop and the report (as test_up's)."""


def test_the_inside_point_holds_live_as_in_the_simulator(tmp_path):
    sets = []
    for assignment in api.overrides_to_sets(INSIDE):
        sets += ["--set", assignment]
    record = tmp_path / "run.mcap"
    argv = [sys.executable, "-m", "phalanx", "up", str(SCENARIO), "--port", str(free_port())]
    argv += ["--run-dir", str(tmp_path / "run"), "--record", str(record), "--no-scans"]
    argv += ["--duration", str(DURATION_S), "--no-restart", *sets]
    up = Process(argv, tmp_path / "up.log")
    try:
        assert wait_until(lambda: up.popen.poll() is not None, BOUND_S, 0.2), up.log_text()[-3000:]
    finally:
        up.stop()
    report = json.loads(record.with_suffix(".report.json").read_text())
    sim = api.run(SCENARIO, overrides=INSIDE, duration=DURATION_S)
    assert sim.final_shape_error_m < 0.02 and sim.settled
    assert report["final_shape_error_m"] < 0.02, up.log_text()[-3000:]
    assert abs(report["final_shape_error_m"] - sim.final_shape_error_m) < 0.01
    ticks: dict[int, list[int]] = {}
    for m in stream_messages(record, include_scans=False):
        if isinstance(m.message, Telemetry):
            ticks.setdefault(m.message.robot, []).append(m.message.tick)
    kept = [len(t) / (max(t) - min(t) + 1) for t in ticks.values()]
    assert sorted(ticks) == [1, 2, 3, 4]
    assert 0.6 < float(np.mean(kept)) < 0.8, kept  # 30 % of the telemetry lost in the agents' processes
