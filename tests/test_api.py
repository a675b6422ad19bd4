"""phalanx.api: a run's metrics without the command line, the same as the report of its file."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from phalanx import api
from phalanx.analysis.report import compute_report
from phalanx.errors import InputError
from phalanx.recording import read_recording


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "run.mcap"
    return api.run("paper_static_calibrated", overrides={"sensor": "ideal"}, seed=5, duration=20, record=out)


def test_in_memory_metrics_equal_the_recorded_files(recorded):
    in_memory = api.run("paper_static_calibrated", overrides={"sensor": "ideal"}, seed=5, duration=20)
    assert in_memory.recording is None
    assert in_memory.row() == recorded.row()
    rep = compute_report(read_recording(recorded.recording))
    assert rep.final_shape_error_m == recorded.final_shape_error_m
    assert rep.settling_time_s == recorded.settling_time_s


def test_metrics_against_the_truth_computed_by_hand(recorded):
    truth = read_recording(recorded.recording).truth
    closest = min(
        float(np.hypot(*(truth.positions[t, i] - truth.positions[t, j])))
        for t in range(len(truth))
        for i, j in itertools.combinations(range(truth.positions.shape[1]), 2)
    )
    assert recorded.min_distance_m == pytest.approx(closest)
    fastest = max(math.hypot(*v) for v in truth.velocities.reshape(-1, 2))
    assert recorded.max_speed_m_s == pytest.approx(fastest)
    mu = [abs(e.mu_error_m) for e in recorded.report.edges if e.mu_error_m is not None]
    assert recorded.mu_error_max_m == max(mu)
    assert recorded.settled == (recorded.report.settling_time_s is not None)


def test_overrides_and_seed_reach_the_scenario():
    scn = api.load("paper_static_calibrated", {"gains.kappa": 2.5, "sensor": "ideal", "network.scan.delay_s": 0.1}, 9)
    assert scn.gains.kappa == 2.5 and scn.sensor == "ideal" and scn.seed == 9
    assert scn.network is not None and scn.network.scan.delay_s == 0.1


def test_a_bad_override_names_the_field_and_the_fix():
    with pytest.raises(InputError, match="gains.kapa"):
        api.run("paper_static_calibrated", overrides={"gains.kapa": 1.0}, duration=1)
    with pytest.raises(InputError, match="duration"):
        api.run("paper_static_calibrated", duration=-1)
