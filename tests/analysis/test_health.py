"""The health metrics, once: each function against a computation written out independently, and
the status table, the cockpit and the report giving the same numbers for the same run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phalanx.analysis import health
from phalanx.analysis.report import compute_report
from phalanx.recording import read_recording, stream_messages
from phalanx.runtime.status import FleetStatus
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep
from phalanx.view.state import ViewState
from phalanx.wire.messages import OperatorCommand, Telemetry, Truth, WorldMeta

# ---------------------------------------------------------------- each function, written out


def ramp_by_hand(commands, t):
    """The commanded scale at one time, with plain floats: the newest command's ramp."""
    s = 1.0
    for t0, s0, target, rate in commands:
        if t >= t0:
            moved = min(abs(rate) * (t - t0), abs(target - s0))
            s = s0 + math.copysign(moved, target - s0) if target != s0 else s0
    return s


def test_commanded_scale_follows_each_commands_ramp_from_its_time():
    commands = [(2.0, 1.0, 1.2, 0.05), (5.0, 1.15, 0.9, -0.1), (9.0, 0.9, 0.9, 0.0)]
    t = np.linspace(0.0, 12.0, 121)
    scale, rate = health.commanded_scale(commands, t)
    np.testing.assert_allclose(scale, [ramp_by_hand(commands, x) for x in t], atol=1e-12)
    assert scale[t < 2.0].tolist() == [1.0] * int(np.sum(t < 2.0))
    assert rate[(t > 2.0) & (t < 5.0)] == pytest.approx(0.05)  # 1 -> 1.2 takes 4 s: still ramping at 5 s
    assert rate[(t > 5.0) & (t < 7.5)] == pytest.approx(-0.1) and np.all(rate[t > 7.6] == 0.0)
    assert health.commanded_scale([], [3.0])[0].tolist() == [1.0]


def test_shape_errors_are_true_distances_minus_the_scaled_desired_ones():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(7, 4, 2))
    edges = [(1, 2), (2, 3), (2, 4), (1, 4), (3, 4)]
    d = rng.uniform(0.5, 1.5, size=5)
    s = rng.uniform(0.8, 1.2, size=7)
    got = health.shape_errors(p, edges, d, s)
    want = [[math.dist(p[k, i - 1], p[k, j - 1]) - s[k] * dk for (i, j), dk in zip(edges, d)] for k in range(7)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert health.shape_error(p[3], edges, d, s[3]) == pytest.approx(max(abs(x) for x in want[3]))
    broken = p[0].copy()
    broken[2, 0] = np.nan
    assert health.shape_error(broken, edges, d, 1.0) == math.inf
    assert health.shape_error(p[0], [], [], 1.0) == 0.0


def test_lost_neighbours_counts_tick_neighbour_pairs():
    tracked = np.array([[1, 1, 1], [1, 0, 1], [0, 0, 1], [1, 1, 1]], dtype=bool)
    pairs = [(k, c) for k in range(4) for c in range(3)]
    lost = sum(1 for k, c in pairs if not tracked[k, c])
    assert health.lost_neighbours(tracked) == pytest.approx(lost / len(pairs))  # 3 of 12
    np.testing.assert_allclose(health.lost_neighbours_each(tracked), [1 / 4, 2 / 4, 0.0])
    assert math.isnan(health.lost_neighbours(np.zeros((0, 3), dtype=bool)))


def test_telemetry_gaps_count_ticks_never_received_and_a_restart_starts_again():
    received = [0, 1, 2, 4, 5, 8, 9, 9] + [0, 1, 3]  # 3, 6, 7 lost; a restart; 2 lost
    first_run, second_run = set(received[:8]), set(received[8:])
    expected = (max(first_run) - min(first_run) + 1) + (max(second_run) - min(second_run) + 1)
    missing = expected - len(first_run) - len(second_run)
    assert health.telemetry_gaps(received) == pytest.approx(missing / expected)  # 4 of 14
    assert health.telemetry_gaps([7]) == 0.0 and health.telemetry_gaps(range(50)) == 0.0


def test_ticks_on_time_means_a_period_within_half_a_nominal_period():
    periods = [0.2, 0.1, 0.0999, 0.3, 0.3001, 0.19, np.nan]
    on_time = [abs(x - 0.2) <= 0.1 if math.isfinite(x) else False for x in periods]
    assert health.ticks_on_time(periods, 5.0).tolist() == on_time


# ---------------------------------------------------------------- the same run, three consumers


@pytest.fixture(scope="module")
def scaled_run(tmp_path_factory):
    """10 s of the paper's square (ideal sensor) scaled 1 -> 1.2 over 10 s from 3 s: still ramping
    at the end; the recording and its path."""
    tmp = tmp_path_factory.mktemp("health")
    scn_path = tmp / "scaled.toml"
    scn_path.write_text(
        'fleet = "paper"\nseed = 3\nduration_s = 10.0\nsensor = "ideal"\n'
        '[[script]]\naction = "scale"\nat_s = 3.0\nfactor = 1.2\nover_s = 10.0\n'
    )
    out = tmp / "run.mcap"
    run_lockstep(load_scenario(scn_path), None, out)
    return read_recording(out), out


def test_status_cockpit_and_report_give_one_shape_error_for_one_run(scaled_run):
    recording, path = scaled_run
    scenario = recording.scenario
    status = FleetStatus(scenario, clock=lambda: 0.0)
    view = ViewState()
    t_last = 0.0
    for _topic, log_ns, msg in stream_messages(path, include_scans=False):
        t = (log_ns - recording.start_ns) / 1e9
        if isinstance(msg, WorldMeta):
            view.on_meta(msg, t)
        elif isinstance(msg, Truth):
            status.truth(msg, now=t)
            view.on_truth(msg, t)
            t_last = t
        elif isinstance(msg, Telemetry):
            status.telemetry(msg, now=t)
            view.on_telemetry(msg, t)
        elif isinstance(msg, OperatorCommand):
            status.operator(msg, now=t)
            view.on_operator(msg, t)
    report = compute_report(recording)
    frame = view.frame(t_last)
    # independent: the last truth sample against the ramp of the scenario's one scale command
    p = recording.truth.positions[-1]
    t0 = min(float(o.t[np.flatnonzero(o.scale_target == 1.2)[0]]) for o in recording.operator.values())
    assert t0 == pytest.approx(3.0, abs=0.25)  # first recorded when the script player sent it
    scale = ramp_by_hand([(t0, 1.0, 1.2, 0.02)], recording.truth.t[-1])
    assert 1.05 < scale < 1.2  # mid-ramp: a median or mean of the robots' own ramps would differ
    want = max(
        abs(math.dist(p[i - 1], p[j - 1]) - scale * d) for (i, j), d in zip(scenario.edges, scenario.distances_m)
    )
    assert report.final_shape_error_m == pytest.approx(want, abs=2e-4)
    assert status.true_error_m == pytest.approx(report.final_shape_error_m, abs=1e-9)
    assert max(abs(e["err"]) for e in frame["edges"]) == pytest.approx(report.final_shape_error_m, abs=1e-5)
    assert frame["scale"] == pytest.approx(report.final_scale, abs=1e-4)


def test_status_cockpit_and_report_agree_on_lost_gaps_and_on_time(scaled_run):
    recording, path = scaled_run
    scenario = recording.scenario
    status = FleetStatus(scenario, clock=lambda: 0.0)
    view = ViewState(scenario)
    dropped = 0
    tel = [(log_ns, msg) for _, log_ns, msg in stream_messages(path, include_scans=False) if isinstance(msg, Telemetry)]
    last = {r.id: [m for _, m in tel if m.robot == r.id][-health.WINDOW_TICKS :] for r in scenario.robots}
    for msgs in last.values():
        for k, m in enumerate(msgs):
            if k % 5 == 2:  # every fifth message never arrives
                dropped += 1
                continue
            status.telemetry(m, now=0.0)
            view.on_telemetry(m, 0.0)
    snap = status.snapshot()["robots"]
    rows = {r["id"]: r for r in view.frame(0.0)["robots"]}
    for robot, msgs in last.items():
        got = [m for k, m in enumerate(msgs) if k % 5 != 2]
        span = got[-1].tick - got[0].tick + 1
        gaps = 100 * (span - len(got)) / span
        assert snap[robot]["gaps_pct"] == pytest.approx(gaps) and rows[robot]["gaps"] == pytest.approx(gaps, abs=0.05)
        pairs = [flag for m in got for flag in m.tracked]
        lost = 100 * pairs.count(False) / len(pairs)
        assert snap[robot]["lost_pct"] == pytest.approx(lost) and rows[robot]["lost"] == pytest.approx(lost, abs=0.05)
        on_time = 100 * np.mean([abs(m.tick_period - 0.2) <= 0.1 for m in got])
        assert snap[robot]["on_time_pct"] == pytest.approx(on_time)
        assert rows[robot]["on_time"] == pytest.approx(on_time, abs=0.05)
    assert dropped > 0
    whole = {r.robot: r for r in compute_report(recording).per_robot}
    for robot in last:
        series = recording.telemetry[robot]
        assert whole[robot].telemetry_gaps == 0.0  # the simulator loses nothing
        assert whole[robot].lost_fraction == pytest.approx(1.0 - series.tracked.mean())
        want = np.mean(np.abs(series.tick_period - 0.2) <= 0.1)
        assert whole[robot].on_time_fraction == pytest.approx(want)


@pytest.mark.parametrize(("n", "band_mm"), [(1, 20.0), (3, 20.0), (4, 20.0), (9, 30.0), (16, 40.0), (64, 80.0)])
def test_the_shape_band_is_the_squares_up_to_four_robots_and_grows_with_the_square_root_beyond(n, band_mm):
    assert health.shape_band_m(n) * 1e3 == pytest.approx(band_mm)


def test_the_report_settles_a_fleet_within_its_own_band():
    from phalanx.runtime.supervisor import fleet_size_overrides
    from phalanx.scenario.examples import find_scenario

    sets, _ = fleet_size_overrides(find_scenario(None), [], 9)
    scn = load_scenario(find_scenario(None), [*sets, 'sensor="ideal"'])
    report = compute_report(run_lockstep(scn, 2.0, in_memory=True).recorded)
    assert report.tolerance_m == pytest.approx(0.03)
    square = compute_report(run_lockstep(load_scenario(None, ['sensor="ideal"']), 2.0, in_memory=True).recorded)
    assert square.tolerance_m == pytest.approx(0.02)
