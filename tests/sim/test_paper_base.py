"""The paper's two outcomes from the paper's own mechanism, at a small scale (one seed, 60 s; the
full numbers, seeds 1-5 and 300 s, are ``python experiments/reproduce.py --part bases``).

The paper profile (nearest returns, spikes included, plain commands; 120 s calibrated, so that
the estimates averaged over the last 30 s have converged) on the PI base, with the
example's biases and the LIDAR: uncalibrated, the square moves along the pure law's drift at
about its rate, which the dead-zone base does not do; calibrated, it stands still once the
estimators have converged, and the estimates end near the truth. Real lock-step runs, their
recordings written and read back.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phalanx.analysis.report import compute_report
from phalanx.core import control, shapes
from phalanx.recording.reader import read_recording
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep

PAPER = ["agent.profile='paper'", "duration_s=60", "seed=1"]
DEADZONE = ["world.base='deadzone'", "world.friction_kinetic_m_s=0.015"]


def pure_law_drift(bias: np.ndarray) -> np.ndarray:
    """The pure law's steady drift (2,) [m/s; shape frame] on the square, every robot controlling
    every edge with its own range bias: integrated here from the desired shape, apart from the
    world and the agents."""
    sq = shapes.square()
    offsets = np.column_stack([bias[sq.edges[:, 0]], bias[sq.edges[:, 1]]])
    p = sq.positions.copy()
    for _ in range(4000):
        p = p + 0.05 * control.stacked_velocity(sq.edges, p, sq.distances, kappa=1.0, range_offsets=offsets)
    return control.stacked_velocity(sq.edges, p, sq.distances, kappa=1.0, range_offsets=offsets).mean(axis=0)


def lockstep(tmp_path: Path, example: str, overrides: list[str]):
    scn = load_scenario(example, overrides)
    out = tmp_path / f"{example}-{len(overrides)}.mcap"
    run_lockstep(scn, None, out)
    rec = read_recording(out)
    return scn, rec, compute_report(rec)


def centroid_motion(rec, since_s: float) -> np.ndarray:
    """The centroid's displacement (2,) [m; world frame] from ``since_s`` to the end."""
    t, c = rec.truth.t, rec.truth.centroids
    return c[-1] - c[np.searchsorted(t, since_s)]


@pytest.mark.slow
def test_uncalibrated_the_pi_base_carries_the_biases_drift_and_the_dead_zone_does_not(tmp_path):
    scn, rec, _ = lockstep(tmp_path, "paper_static_uncalibrated", PAPER)
    pure = pure_law_drift(np.array([r.range_bias_m for r in scn.robots]))
    assert np.linalg.norm(pure) == pytest.approx(3.317e-3, rel=0.01)  # the paper's metre in five minutes
    moved = centroid_motion(rec, 20.0)
    expect = 40.0 * np.linalg.norm(pure)
    assert 0.6 * expect < np.linalg.norm(moved) < 1.6 * expect
    angle = math.degrees(math.acos(moved @ pure / (np.linalg.norm(moved) * np.linalg.norm(pure))))
    assert angle < 30.0
    _, rec_dz, _ = lockstep(tmp_path, "paper_static_uncalibrated", PAPER + DEADZONE)
    assert np.linalg.norm(centroid_motion(rec_dz, 20.0)) < 0.5 * np.linalg.norm(moved)


@pytest.mark.slow
def test_calibrated_the_pi_base_stands_still_once_the_estimators_converged(tmp_path):
    _, _, rep = lockstep(tmp_path, "paper_static_calibrated", PAPER + ["duration_s=120"])
    assert rep.wander_from_s == 30.0
    assert rep.centroid_wander_m < 0.01
    errors = [abs(e.mu_error_m) for e in rep.edges if e.mu_error_m is not None]
    # 0.43 mm at worst for this seed at 120 s (docs/REPRODUCTION.md gives seeds 1-5 at 300 s; 3.3 mm
    # with the spikes at 2 % per beam, whose mean the estimators take for bias); the dead-zone base
    # leaves them about 10 mm off (a robot frozen under the breakaway holds its error)
    assert len(errors) == 5 and max(errors) < 0.001


NO_BIAS = [f"robots.{i}.range_bias_m=0" for i in range(1, 5)]
START_ON_SHAPE = ["randomize.position_spread_m=0"]
HELD = ["world.base='deadzone'", "world.friction_deadzone_m_s=0.9", "world.friction_kinetic_m_s=0.9"]


def reading_offsets(rec) -> np.ndarray:
    """Each edge's tail and head mean reading minus the true distance (m, 2) [m] of a square held still."""
    truth = rec.truth.positions[-1]
    sq = shapes.square()
    out = np.zeros((len(sq.edges), 2))
    for k, (a, b) in enumerate(sq.edges):
        for end, (i, j) in enumerate(((a + 1, b + 1), (b + 1, a + 1))):
            tel = rec.telemetry[i]
            r = tel.ranges[:, tel.neighbors.index(j)]
            out[k, end] = np.mean(r[np.isfinite(r) & (tel.t > 2.0)]) - np.linalg.norm(truth[i - 1] - truth[j - 1])
    return out


def offsets_drift(offsets: np.ndarray) -> np.ndarray:
    """The pure law's steady drift (2,) [m/s; shape frame] with per-end reading offsets (m, 2) [m]."""
    sq = shapes.square()
    p = sq.positions.copy()
    for _ in range(4000):
        p = p + 0.05 * control.stacked_velocity(sq.edges, p, sq.distances, kappa=1.0, range_offsets=offsets)
    return control.stacked_velocity(sq.edges, p, sq.distances, kappa=1.0, range_offsets=offsets).mean(axis=0)


def spikes_drift_and_motion(tmp_path: Path, outlier_probability: float) -> tuple[np.ndarray, np.ndarray]:
    """The pure law's drift (2,) [m/s] from the mean reading errors of the square held still, and the
    zero-bias square's motion (2,) [m] on the PI base from t = 10 s to 90 s, with the same seed (the
    same headings, so the same chassis in line) and ``outlier_probability`` for the spikes."""
    base = ["agent.profile='paper'", "seed=1", f"world.lidar.outlier_probability={outlier_probability}"]
    base += NO_BIAS + START_ON_SHAPE
    _, held, _ = lockstep(tmp_path, "paper_static_uncalibrated", base + HELD + ["duration_s=60"])
    _, rec, _ = lockstep(tmp_path, "paper_static_uncalibrated", base + ["duration_s=90"])
    return offsets_drift(reading_offsets(held)), centroid_motion(rec, 10.0)


@pytest.mark.slow
def test_the_spikes_mean_is_a_bias_of_its_own_and_the_zero_bias_square_drifts_with_it(tmp_path):
    """A beam that hits a neighbour's chassis reads short, always, and only where the chassis is in
    line: at 2 % per beam (the examples' chance before it was measured) the spikes' mean is an
    offset of millimetres on some edge ends only, which the pure law turns into a drift as it does a
    bias, and the zero-bias square on the PI base moves along that drift at about its rate."""
    drift, moved = spikes_drift_and_motion(tmp_path, 0.02)
    # seed 1: robot 3's readings of robot 2 spiked 9 % of the time, 3.8 mm short on average: 1.5 mm/s
    assert np.linalg.norm(drift) > 1.0e-3
    angle = math.degrees(math.acos(moved @ drift / (np.linalg.norm(moved) * np.linalg.norm(drift))))
    assert angle < 30.0  # 16 degrees
    assert 0.5 < np.linalg.norm(moved) / (80.0 * np.linalg.norm(drift)) < 1.5  # 0.76


@pytest.mark.slow
def test_at_the_examples_spike_chance_the_zero_bias_square_stands(tmp_path):
    """At the examples' 0.2 % per beam the mean reading errors drift the pure law at under a tenth of
    the example's biases' 3.3 mm/s, and the zero-bias square stays within 3 cm."""
    drift, moved = spikes_drift_and_motion(tmp_path, 0.002)
    assert np.linalg.norm(drift) < 0.33e-3  # 0.06 mm/s
    assert np.linalg.norm(moved) < 0.03  # 0.3 cm
