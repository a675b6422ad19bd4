"""compute_report against hand computations on synthetic recordings."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from phalanx.analysis.report import (
    commanded_scale,
    compute_report,
    format_report,
    report_from_json,
    report_to_json,
    settling_index,
    true_discrepancy,
)
from phalanx.core.motion import motion_basis
from phalanx.errors import InputError
from phalanx.recording import McapRecorder, read_recording
from phalanx.wire import keys
from phalanx.wire.messages import OperatorCommand, VelocityCommand, pack_f32
from tests.recording import synthetic

# scenario.estimates for the paper square: 1 estimates 1-2 and 1-4, 2 estimates 2-3 and 2-4, 4 estimates 3-4
B1, B2, B3, B4 = synthetic.BIASES
MU_TRUE = {(1, 2): B1 - B2, (2, 3): B2 - B3, (2, 4): B2 - B4, (1, 4): B1 - B4, (3, 4): B4 - B3}
ESTIMATOR = {(1, 2): 1, (2, 3): 2, (2, 4): 2, (1, 4): 1, (3, 4): 4}


def _read(tmp_path, name="run.mcap", **kw):
    run = synthetic.build(scans=False, **kw)
    path = tmp_path / name
    synthetic.record(path, run)
    return read_recording(path), run


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    rec, _ = _read(tmp_path_factory.mktemp("rep"))
    return rec, compute_report(rec)


def test_settling_time_and_drift(settled):
    _, rep = settled
    assert rep.robots == 4 and rep.fleet == "paper" and rep.shape == rep.shape
    assert rep.duration_s == pytest.approx(13.0, abs=1e-3)
    assert rep.settling_time_s == pytest.approx(3.0)
    assert rep.centroid_drift_m == pytest.approx(0.5, abs=1e-5)  # nothing commanded: all of it is drift
    assert rep.centroid_displacement_m == pytest.approx(0.5, abs=1e-5)
    assert rep.commanded_displacement_m == 0.0 and not rep.driven
    assert rep.final_shape_error_m < 1e-5
    assert rep.rms_shape_error_m < 1e-5
    assert rep.final_speed_max_m_s == pytest.approx(0.05, rel=1e-5)
    assert rep.final_scale == 1.0
    assert rep.truth_samples == 261 and rep.truth_dropped == 2


def test_wander_after_convergence_counts_only_the_motion_from_its_start(settled):
    """13 s recorded: the wander starts at half the run (6.5 s, before 30 s); the centroid moves
    0.5 m linearly from 3 s to 13 s, so 0.5 * 6.5 / 10 m of it after 6.5 s."""
    rec, rep = settled
    assert rep.wander_from_s == pytest.approx(6.5, abs=1e-3)
    i = int(np.searchsorted(rec.truth.t, rec.truth.t[0] + rep.wander_from_s))
    by_hand = np.linalg.norm(rec.truth.centroids[i:] - rec.truth.centroids[i], axis=1).max()
    assert rep.centroid_wander_m == pytest.approx(by_hand, abs=1e-9)
    assert rep.centroid_wander_m == pytest.approx(0.5 * (13.0 - 6.5) / 10.0, abs=0.003)
    assert "centroid wander after t = 6.5 s: 0.32" in format_report(rep)


def test_edges_mu_true_mu_hat_and_errors_by_end(settled):
    _, rep = settled
    assert [tuple(e.edge) for e in rep.edges] == [(1, 2), (2, 3), (2, 4), (1, 4), (3, 4)]
    for e in rep.edges:
        i, j = e.edge
        assert e.estimator == ESTIMATOR[(i, j)]
        assert e.estimated_by == [ESTIMATOR[(i, j)]]
        assert e.mu_true_m == pytest.approx(MU_TRUE[(i, j)], abs=1e-9)
        assert e.mu_hat_m == pytest.approx(MU_TRUE[(i, j)], abs=1e-6)
        assert e.mu_error_m == pytest.approx(0.0, abs=1e-6)
        assert e.mu_hat_final_m == pytest.approx(MU_TRUE[(i, j)], abs=1e-6)  # the estimates are steady
        assert e.mu_error_final_m == pytest.approx(0.0, abs=1e-6)
        tail, head = (e.mu_hat_tail_m, e.mu_hat_head_m) if e.estimator == i else (e.mu_hat_head_m, e.mu_hat_tail_m)
        assert tail == pytest.approx(MU_TRUE[(i, j)], abs=1e-6) and head is None
        assert e.error_tail_m == pytest.approx(synthetic.tel_error(i, j), rel=1e-5)
        assert e.error_head_m == pytest.approx(synthetic.tel_error(j, i), rel=1e-5)
        assert e.true_distance_m == pytest.approx(e.desired_distance_m, abs=1e-5)


def test_per_robot_extras(settled):
    _, rep = settled
    r3 = rep.per_robot[2]
    assert r3.robot == 3 and r3.ticks == 66 and r3.commands == 66
    assert r3.tick_rate_hz == pytest.approx(5.0, rel=1e-6)
    assert r3.tick_period_mean_s == pytest.approx(0.2)
    assert r3.compute_time_mean_s == pytest.approx(0.003)
    assert r3.dropped == 3
    assert r3.lost_fraction == pytest.approx(10 / (66 * 2))
    assert r3.lost_fraction_by_neighbor == {"2": pytest.approx(10 / 66), "4": 0.0}
    assert rep.per_robot[0].lost_fraction == 0.0
    assert r3.final_speed_m_s == pytest.approx(0.05, rel=1e-5)


def test_mu_true_includes_range_scale_errors(tmp_path):
    scn = synthetic.scenario(scale_errors=(0.002, 0.0, -0.001, 0.0))
    rec, _ = _read(tmp_path, scn=scn)
    rep = compute_report(rec)
    mu = {tuple(e.edge): e.mu_true_m for e in rep.edges}
    assert mu[(1, 2)] == pytest.approx(1.0 * 0.002 + B1 - B2, abs=1e-6)
    assert mu[(2, 4)] == pytest.approx(B2 - B4, abs=1e-6)
    assert mu[(3, 4)] == pytest.approx(1.0 * 0.001 + B4 - B3, abs=1e-6)
    assert true_discrepancy(rec).shape == (len(rec.truth), 5)


def test_never_settled_gives_null_settling_and_drift(tmp_path):
    rec, _ = _read(tmp_path, settle_at=100.0)
    rep = compute_report(rec)
    assert rep.settling_time_s is None and rep.centroid_drift_m is None
    assert rep.final_shape_error_m == pytest.approx(0.1 * math.sqrt(2), rel=1e-5)  # the diagonal, 10 % long
    data = json.loads(report_to_json(rep))
    assert data["settling_time_s"] is None and data["centroid_drift_m"] is None


def _scale_ops():
    def op(robot, seq, scale, target, rate, label):
        return OperatorCommand(
            robot=robot,
            seq=seq,
            neighbors=[],
            sigma_translation=b"",
            sigma_rotation=b"",
            sigma_scaling=b"",
            scale=scale,
            scale_target=target,
            scale_rate=rate,
            label=label,
        )

    out = []
    for r in range(1, 5):
        out.append((0.0, op(r, 1, 1.0, 1.0, 0.0, "hold")))
        out.append((2.0, op(r, 2, 1.0, 1.5, 0.1, "grow")))
        out.append((4.0, op(r, 2, 1.0, 1.5, 0.1, "grow")))  # republished, still in force
    return out


def _ramp(t):
    return 1.0 if t < 2.0 else min(1.5, 1.0 + 0.1 * (t - 2.0))


def test_desired_distance_follows_the_commanded_scale(tmp_path):
    rec, _ = _read(tmp_path, op_messages=_scale_ops(), scale_fn=_ramp)
    np.testing.assert_allclose(
        commanded_scale(rec, [0.0, 1.9, 3.0, 6.0, 7.5, 12.0]), [1.0, 1.0, 1.1, 1.4, 1.5, 1.5], atol=1e-6
    )
    rep = compute_report(rec)
    assert rep.final_scale == pytest.approx(1.5)
    assert rep.settling_time_s == pytest.approx(0.0)
    assert rep.final_shape_error_m < 1e-5
    assert rep.edges[0].desired_distance_m == pytest.approx(1.5)
    unscaled, _ = _read(tmp_path, name="unscaled.mcap", scale_fn=_ramp)
    assert compute_report(unscaled).final_shape_error_m == pytest.approx(0.5 * math.sqrt(2), rel=1e-5)


def _translate_ops(scn, v_world, omega=0.0):
    shape = scn.shape_positions()
    e = scn.edge_index()
    basis = motion_basis(e, shape)
    c, s = math.cos(synthetic.THETA), math.sin(synthetic.THETA)
    v_shape = np.array([[c, s], [-s, c]]) @ np.asarray(v_world)  # R(theta)^T
    out = []
    for seq, t, v, w in ((1, 0.0, (0.0, 0.0), 0.0), (2, 3.0, tuple(v_shape), omega)):
        for i in range(scn.n):
            ks = basis.edge_index[i]
            others = np.where(e[ks, 0] == i, e[ks, 1], e[ks, 0])
            sig = basis.sigmas(i, vx=v[0], vy=v[1])
            zero = pack_f32(np.zeros(len(sig)))
            rot = pack_f32(basis.sigmas(i, omega=w))
            out.append(
                (
                    t,
                    OperatorCommand(
                        robot=i + 1,
                        seq=seq,
                        neighbors=[int(o) + 1 for o in others],
                        sigma_translation=pack_f32(sig),
                        sigma_rotation=rot,
                        sigma_scaling=zero,
                        label="stop" if seq == 1 else "translate",
                    ),
                )
            )
    return out


def test_operator_following_compares_centroid_velocity_with_the_command(tmp_path):
    scn = synthetic.scenario()
    rec, _ = _read(tmp_path, scn=scn, op_messages=_translate_ops(scn, (0.05, 0.0)))
    rep = compute_report(rec)
    first, second = rep.operator_following
    assert first.seq == 1 and first.commanded_speed_m_s == pytest.approx(0.0, abs=1e-7)
    assert second.seq == 2 and second.label == "translate"
    assert second.start_s == pytest.approx(3.0) and second.end_s == pytest.approx(13.0)
    assert second.commanded_speed_m_s == pytest.approx(0.05, rel=1e-5)
    assert second.centroid_speed_m_s == pytest.approx(0.05, rel=1e-5)
    assert second.velocity_error_m_s < 1e-5
    assert abs(second.omega_rad_s) < 1e-6 and abs(second.commanded_omega_rad_s) < 1e-6
    assert "translate" in format_report(rep)
    # the centroid moved 0.5 m, all of it commanded: no drift
    assert rep.driven
    assert rep.centroid_displacement_m == pytest.approx(0.5, abs=1e-5)
    assert rep.commanded_displacement_m == pytest.approx(0.5, rel=1e-4)
    assert rep.centroid_drift_m < 1e-4
    assert second.settling_time_s <= 0.05 + 1e-6  # settled at its first truth sample


def test_drift_is_what_the_command_did_not_ask_for(tmp_path):
    """Commanded 0.05 m/s along world y while the centroid goes along x: all of both is drift."""
    scn = synthetic.scenario()
    rec, _ = _read(tmp_path, scn=scn, op_messages=_translate_ops(scn, (0.0, 0.05)))
    rep = compute_report(rec)
    assert rep.centroid_displacement_m == pytest.approx(0.5, abs=1e-5)
    assert rep.commanded_displacement_m == pytest.approx(0.5, rel=1e-4)
    assert rep.centroid_drift_m == pytest.approx(0.5 * math.sqrt(2), rel=1e-4)


@pytest.mark.parametrize("reflect", [False, True])
def test_operator_following_measures_rotation_in_the_shape_frame(tmp_path, reflect):
    """A spinning formation (mirrored or not) turns at the commanded rate in its own frame."""
    scn = synthetic.scenario()
    rec, _ = _read(
        tmp_path,
        scn=scn,
        drift_m=0.0,
        spin=0.1,
        reflect=reflect,
        op_messages=_translate_ops(scn, (0.0, 0.0), omega=0.1),
    )
    rep = compute_report(rec)
    seg = rep.operator_following[1]
    assert seg.commanded_omega_rad_s == pytest.approx(0.1, rel=1e-5)
    assert seg.omega_rad_s == pytest.approx(0.1, rel=1e-4)
    assert rep.final_shape_error_m < 1e-5


def test_json_round_trip_and_summary(settled):
    _, rep = settled
    text = report_to_json(rep)
    data = json.loads(text)
    for key in (
        "duration_s",
        "robots",
        "settling_time_s",
        "centroid_drift_m",
        "final_shape_error_m",
        "final_speed_max_m_s",
        "edges",
    ):
        assert key in data
    assert set(data["edges"][0]) >= {
        "edge",
        "estimator",
        "estimated_by",
        "mu_true_m",
        "mu_hat_m",
        "error_tail_m",
        "error_head_m",
    }
    assert report_from_json(text) == rep
    summary = format_report(rep)
    assert "settling" in summary and "3.00 s" in summary and "1-2" in summary


def test_settling_index():
    assert settling_index(np.array([False, True, False, True, True])) == 3
    assert settling_index(np.array([True, True])) == 0
    assert settling_index(np.array([True, False])) is None
    assert settling_index(np.array([], dtype=bool)) is None


def test_report_needs_scenario_and_truth(tmp_path):
    path = tmp_path / "bare.mcap"
    with McapRecorder(path, "paper") as rec:
        rec.write(keys.cmd("paper", 1), VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.0, vy=0.0), 0)
    with pytest.raises(InputError, match="world/meta"):
        compute_report(read_recording(path))
    rec, _ = _read(tmp_path, name="r.mcap")
    with pytest.raises(InputError, match="window_s"):
        compute_report(rec, window_s=0)


def test_segment_rotation_rate_keeps_precision_at_absolute_clock_times() -> None:
    """A rate fitted over epoch-sized times equals the fit over times from zero; no RankWarning."""
    from phalanx.analysis.report import _slope

    rng = np.random.default_rng(1)
    t = 1.7e9 + np.sort(rng.uniform(0.0, 30.0, 200))
    angle = 0.05 * (t - t[0]) + rng.normal(0.0, 1e-3, t.size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _slope(t, angle) == pytest.approx(np.polyfit(t - t[0], angle, 1)[0], rel=1e-9)
    assert _slope(np.full(3, 5.0), np.arange(3.0)) is None
