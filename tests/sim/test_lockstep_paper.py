"""The paper's experiments, lock-stepped on simulated time, judged from their recordings."""

import json
from pathlib import Path

import numpy as np
import pytest

from phalanx.analysis.report import compute_report, report_to_json
from phalanx.recording import read_recording
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run(tmp_path, name, overrides=(), duration=None):
    scn = load_scenario(EXAMPLES / name, list(overrides))
    out = tmp_path / f"{Path(name).stem}.mcap"
    run_lockstep(scn, duration, out)
    rec = read_recording(out)
    return rec, json.loads(report_to_json(compute_report(rec)))


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    return run(tmp_path_factory.mktemp("cal"), "paper_static_calibrated.toml")


def test_calibrated_square_settles_fast_and_stays_put(calibrated):
    rec, rep = calibrated
    assert rep["duration_s"] == pytest.approx(120, abs=0.5)
    assert rep["settling_time_s"] is not None and rep["settling_time_s"] < 5.0
    assert rep["final_shape_error_m"] < 0.02
    # While the estimators converge the square translates by a centimetre or two (their
    # transient acts as a passing bias; docs/REPRODUCTION.md); after that it stays put.
    assert rep["centroid_drift_m"] < 0.03
    centroid = rec.truth.positions.mean(axis=1)
    after_transient = centroid[np.searchsorted(rec.truth.t, 30.0) :]
    assert np.linalg.norm(after_transient - after_transient[0], axis=1).max() < 0.01


def test_calibrated_mu_hats_match_the_true_discrepancies(calibrated):
    _, rep = calibrated
    for edge in rep["edges"]:
        assert edge["estimator"] is not None
        assert abs(edge["mu_hat_m"] - edge["mu_true_m"]) < 0.001, edge


def test_calibrated_edge_errors_go_to_zero_at_both_ends(calibrated):
    _, rep = calibrated
    for edge in rep["edges"]:
        # the estimating end's error is net of its estimate; both ends see ~0 in steady state
        assert abs(edge["error_tail_m"]) < 0.003 and abs(edge["error_head_m"]) < 0.003, edge


def test_agents_ran_on_their_own_clocks(calibrated):
    """From the run itself: each robot's telemetry stamps (its own clock) against the log time
    (the simulated world clock, after the recording epoch) give its offset, skew and jittery period."""
    rec, _ = calibrated
    offsets, slopes = {}, {}
    for robot, tel in rec.telemetry.items():
        world = tel.t  # the world clock (log time is on the scenario's recording epoch)
        slope, offset = np.polyfit(world, tel.stamp, 1)
        slopes[robot], offsets[robot] = slope, offset
        periods = np.diff(tel.stamp)
        assert periods.mean() == pytest.approx(0.2, rel=0.01)  # 5 Hz on its own clock
        assert periods.std() > 0.002  # jittery
        assert np.all(periods > 0)  # never reordered
    assert max(offsets.values()) - min(offsets.values()) > 600  # minutes to hours apart
    assert max(slopes.values()) - min(slopes.values()) > 0.01  # skews a few percent apart
    for r in rec.scenario.robots:  # and they are the clocks the scenario gave each robot
        assert offsets[r.id] == pytest.approx(r.clock_offset_s, abs=0.05)
        assert slopes[r.id] == pytest.approx(1.0 + r.clock_skew, abs=1e-3)


@pytest.mark.slow
def test_uncalibrated_square_wanders(tmp_path):
    _, rep = run(tmp_path, "paper_static_uncalibrated.toml")
    assert rep["duration_s"] == pytest.approx(300, abs=0.5)
    assert rep["settling_time_s"] is not None and rep["settling_time_s"] < 10.0
    # the biases make the pure law drift at 3.3 mm/s, and the compensator executes it: a metre
    assert 0.8 < rep["centroid_drift_m"] < 1.2


def _pure_law_drift_speed(scn) -> float:
    """The steady drift speed [m/s] of the law on exact geometry, every robot controlling every
    edge with its own biased reading, no noise, no friction: integrated here from the shape."""
    from phalanx.core import control

    e = scn.edge_index()
    bias = np.array([r.range_bias_m for r in scn.robots])
    offsets = np.column_stack([bias[e[:, 0]], bias[e[:, 1]]])
    p = scn.shape_positions().copy()
    d = np.asarray(scn.distances_m)
    for _ in range(4000):
        p = p + 0.05 * control.stacked_velocity(e, p, d, range_offsets=offsets)
    return float(np.linalg.norm(control.stacked_velocity(e, p, d, range_offsets=offsets).mean(axis=0)))


@pytest.mark.slow
def test_compensated_uncalibrated_square_drifts_at_the_pure_law_rate(tmp_path):
    """Friction compensation executes the law: through the paper's 1.5 cm/s dead-zone, with an
    ideal noise-free sensor, the square drifts within 2 % of the pure law's speed."""
    rec, _ = run(
        tmp_path,
        "paper_static_uncalibrated.toml",
        ["sensor='ideal'", "world.lidar.noise_fraction=0", "world.lidar.noise_floor_m=0"],
    )
    t, c = rec.truth.t, rec.truth.centroids
    i = np.searchsorted(t, 100.0)
    speed = np.linalg.norm(c[-1] - c[i]) / (t[-1] - t[i])
    reference = _pure_law_drift_speed(rec.scenario)
    assert reference == pytest.approx(0.0033, abs=0.0001)  # the paper's metre in five minutes
    assert speed == pytest.approx(reference, rel=0.02)


def test_edges_estimated_at_both_ends_report_both_estimates_and_their_difference(tmp_path):
    text = "\n".join(
        [
            'fleet = "lat"',
            "seed = 3",
            "duration_s = 60.0",
            'sensor = "ideal"',
            "[formation]",
            'shape = "lattice"',
            "robots = 9",
            "[world]",
            "friction_deadzone_m_s = 0.0",
            "[world.lidar]",
            "noise_fraction = 0.0",
            "noise_floor_m = 0.0",
        ]
    )
    path = tmp_path / "lattice.toml"
    path.write_text(text)
    scn = load_scenario(path)
    run_lockstep(scn, None, tmp_path / "lat.mcap")
    rep = compute_report(read_recording(tmp_path / "lat.mcap"))
    both = [e for e in rep.edges if len(e.estimated_by) == 2]
    assert both, "a 9-robot lattice has redundant edges"
    for e in both:
        assert e.mu_hat_tail_m is not None and e.mu_hat_head_m is not None
        assert e.mu_hat_m == pytest.approx(e.mu_hat_tail_m - e.mu_hat_head_m)
        assert abs(e.mu_error_m) < 1e-4, e
    # neither end's own estimate is the discrepancy (nor minus it): only their difference is
    assert any(abs(e.mu_hat_tail_m - e.mu_true_m) > 1e-3 and abs(e.mu_hat_head_m + e.mu_true_m) > 1e-3 for e in both)
    for e in rep.edges:
        if len(e.estimated_by) == 1:
            assert abs(e.mu_error_m) < 1e-3, e  # the lattice's slowest modes are still settling at 60 s


@pytest.mark.slow
def test_office_drive_follows_the_script_without_losing_a_neighbour(tmp_path):
    rec, rep = run(tmp_path, "paper_office_motion.toml")
    t = rec.truth.t
    centroid = rec.truth.positions.mean(axis=1)
    start = centroid[np.searchsorted(t, 4.5)]
    # the script goes out along a corridor (about 4.5 m east) and comes back home, turned 90 deg
    far = centroid[np.searchsorted(t, 40.0)]
    assert far[0] - start[0] > 3.5
    end = centroid[-1]
    assert np.linalg.norm(end - start) < 0.5
    assert rep["final_shape_error_m"] < 0.03
    # driven on command (out and back: metres travelled, checked above); what nobody commanded is
    # a small part of the net displacement (counted from when the shape first settled, which the
    # robots' shape-first guard brings to the start of the run: the out-and-back then nets out)
    assert rep["driven"]
    assert rep["centroid_drift_m"] < 0.25 * rep["centroid_displacement_m"] + 0.1
    for robot, tel in rec.telemetry.items():
        after_start = tel.t > 5.0
        assert tel.tracked[after_start].all(), f"robot {robot} lost a neighbour"
        # and it actually measures them while the square moves, not just coasts
        measured = tel.ranges[after_start] > 0
        assert measured.mean() > 0.98, f"robot {robot} measured its neighbours on {measured.mean():.1%} of ticks"


def test_same_seed_same_recording(tmp_path):
    scn = load_scenario(EXAMPLES / "paper_static_calibrated.toml", ["sensor=ideal"])
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    run_lockstep(scn, 10.0, a)
    run_lockstep(scn, 10.0, b)
    ra, rb = read_recording(a), read_recording(b)
    np.testing.assert_array_equal(ra.truth.positions, rb.truth.positions)
    for robot in ra.telemetry:
        np.testing.assert_array_equal(ra.telemetry[robot].muhat, rb.telemetry[robot].muhat)


@pytest.mark.parametrize("sensor", ["ideal", "lidar"])
def test_the_run_reports_on_what_its_file_holds(tmp_path, sensor):
    """``phalanx sim`` reports from the messages it recorded, without reading the file back:
    that must be exactly the report ``phalanx report`` computes from the file."""
    scn = load_scenario(EXAMPLES / "paper_office_motion.toml", [f"sensor={sensor}"])
    out = tmp_path / "run.mcap"
    result = run_lockstep(scn, 30.0, out)
    from_file = read_recording(out)
    assert result.recorded is not None
    assert result.recorded.message_counts == from_file.message_counts
    assert (result.recorded.start_ns, result.recorded.end_ns) == (from_file.start_ns, from_file.end_ns)
    assert result.recorded.complete and from_file.complete
    np.testing.assert_array_equal(result.recorded.truth.positions, from_file.truth.positions)
    assert report_to_json(compute_report(result.recorded)) == report_to_json(compute_report(from_file))


def test_a_neighbour_whose_guess_is_outside_the_gate_is_found(tmp_path):
    """A 16-robot lattice whose a-priori guesses spread 0.1 m: with seed 1, robot 7's guess of
    neighbour 6 and robot 15's of 16 lie beyond the 0.3 m gate. The search for a neighbour never
    seen widens from the first scan on, so every robot ends up tracking every neighbour."""
    path = tmp_path / "lattice.toml"
    path.write_text(
        'fleet = "lattice"\nsensor = "lidar"\n[formation]\nshape = "lattice"\nrobots = 16\n'
        "[randomize]\nposition_spread_m = 0.02\nguess_error_m = 0.1\n"
    )
    scn = load_scenario(path, ["seed=1"])
    robots = {r.id: r for r in scn.robots}

    def true_relative(r, j):  # where j stands in r's body frame
        c, s = np.cos(r.heading_rad), np.sin(r.heading_rad)
        dx, dy = np.subtract(robots[j].position_m, r.position_m)
        return c * dx + s * dy, -s * dx + c * dy

    far = {
        (r.id, j)
        for r in scn.robots
        for j, guess in zip(r.neighbors, r.guess_m)
        if np.hypot(*np.subtract(guess, true_relative(r, j))) > scn.agent.gate_m
    }
    assert far, "the scenario no longer puts a guess outside the gate; pick a seed that does"
    out = tmp_path / "run.mcap"
    run_lockstep(scn, 20.0, out)
    rep = json.loads(report_to_json(compute_report(read_recording(out))))
    for robot in rep["per_robot"]:
        for neighbour, lost in robot["lost_fraction_by_neighbor"].items():
            assert lost < 0.5, f"robot {robot['robot']} lost neighbour {neighbour} on {lost:.0%} of ticks"
