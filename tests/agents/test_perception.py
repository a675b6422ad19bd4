"""Scan perception against scans built analytically from known geometry (tests/agents/synthetic.py)."""

import math

import msgspec
import numpy as np
import pytest

from phalanx.agents.circles import PerceptionParams, ScanGeometry, detect_circles
from phalanx.agents.tracker import Perception, associate
from tests.agents import synthetic as S

NEIGHBOURS = np.array([(1.02, 0.03), (0.98, 1.01), (-0.02, 0.99)])  # robots 2, 3, 4 [m; body frame]
WALLS = [((-2.0, -1.5), (4.0, -1.5)), ((4.0, -1.5), (4.0, 3.0))]
TABLE = S.rectangle((-1.2, 0.5), (0.8, 0.5), 0.3)
GEOMETRY = ScanGeometry(S.ANGLE_MIN, S.INCREMENT, S.BEAMS)
PARAMS = PerceptionParams(sensor_radius_m=S.RADIUS)


def housings(centers):
    return [(c, S.RADIUS) for c in centers]


def true_rho(centers):
    c = np.asarray(centers, dtype=float)
    return np.hypot(c[:, 0], c[:, 1])


def sort_by_bearing(circles):
    order = np.argsort(np.arctan2(circles.centers[:, 1], circles.centers[:, 0]))
    return circles.centers[order], circles.rho[order]


def test_noise_free_ranges_match_the_true_centre_distance():
    ranges = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    circles = detect_circles(ranges, GEOMETRY, PARAMS)
    assert len(circles) == 3
    centers, rho = sort_by_bearing(circles)
    expected = NEIGHBOURS[np.argsort(np.arctan2(NEIGHBOURS[:, 1], NEIGHBOURS[:, 0]))]
    np.testing.assert_allclose(rho, true_rho(expected), atol=1e-3)
    np.testing.assert_allclose(centers, expected, atol=2e-3)


@pytest.mark.parametrize("distance", [0.4, 0.8, 1.5, 1.95])
@pytest.mark.parametrize("bearing_deg", [3.0, 91.7, -179.6, 179.9])
def test_ranges_across_distances_and_the_scan_seam(distance, bearing_deg):
    """Up to 2 m a 1-degree scan puts two beams or more on a housing; a neighbour straddling the
    +-180 degree seam is one cluster, not two halves."""
    b = math.radians(bearing_deg)
    center = np.array([[distance * math.cos(b), distance * math.sin(b)]])
    ranges = S.cast(housings(center), [((-5.0, 5.5), (5.0, 5.5))])
    circles = detect_circles(ranges, GEOMETRY, PARAMS)
    assert len(circles) == 1
    assert abs(circles.rho[0] - distance) < 1e-3
    np.testing.assert_allclose(circles.centers[0], center[0], atol=2e-3)


@pytest.mark.parametrize("offset_deg", [0.0, 0.2, 0.4])
def test_a_far_neighbour_seen_by_one_beam_is_found_within_the_housing_radius(offset_deg):
    b = math.radians(40.0 + offset_deg)  # the beam at 40 degrees hits it centrally, off-centre or grazing
    center = np.array([[4.5 * math.cos(b), 4.5 * math.sin(b)]])
    ranges = S.cast(housings(center))
    circles = detect_circles(ranges, GEOMETRY, PARAMS)
    assert len(circles) == 1 and circles.beams[0] == 1
    assert abs(circles.rho[0] - 4.5) < 0.8 * S.RADIUS
    assert np.hypot(*(circles.centers[0] - center[0])) < 4.5 * S.INCREMENT / 2 + S.RADIUS


def test_ranges_with_0_2_percent_noise_are_within_a_few_millimetres():
    rng = np.random.default_rng(3)
    clean = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    expected = true_rho(NEIGHBOURS[np.argsort(np.arctan2(NEIGHBOURS[:, 1], NEIGHBOURS[:, 0]))])
    errors = []
    for _ in range(60):
        noisy = clean * (1.0 + 0.002 * rng.standard_normal(clean.shape))
        circles = detect_circles(noisy, GEOMETRY, PARAMS)
        assert len(circles) == 3
        errors.append(sort_by_bearing(circles)[1] - expected)
    errors = np.abs(np.array(errors))
    assert errors.max() < 6e-3
    assert np.median(errors) < 1.5e-3


def test_walls_furniture_and_other_round_things_are_not_neighbours():
    clutter = [((1.5, -0.7), 0.4), ((-1.0, -0.6), 0.1), ((0.3, -1.2), 0.012)]  # round table, post, thin leg
    cabinet = S.rectangle((-0.6, -1.0), (0.3, 0.2), 0.2)
    ranges = S.cast(clutter, WALLS + TABLE + cabinet)
    circles = detect_circles(ranges, GEOMETRY, PARAMS)
    assert len(circles) == 0


def test_a_rectangle_and_a_wall_next_to_neighbours_do_not_disturb_them():
    near_wall = np.array([(0.0, 1.2)])  # 0.3 m in front of a wall
    ranges = S.cast(housings(near_wall), [((-3.0, 1.5), (3.0, 1.5))] + S.rectangle((1.0, 0.0), (0.5, 0.8)))
    circles = detect_circles(ranges, GEOMETRY, PARAMS)
    assert len(circles) == 1
    assert abs(circles.rho[0] - 1.2) < 1e-3


def beams_on(center, ranges):
    """Beam indices that hit the housing at ``center``."""
    c = np.asarray(center)
    a = S.beam_angles()
    hit = np.abs(np.sin(a - math.atan2(c[1], c[0]))) * np.hypot(*c) <= S.RADIUS
    return np.flatnonzero(hit & (np.cos(a - math.atan2(c[1], c[0])) > 0) & (ranges > 0))


def test_chassis_spikes_are_rejected_and_do_not_bias_the_range():
    ranges = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    on2 = beams_on(NEIGHBOURS[0], ranges)
    on4 = beams_on(NEIGHBOURS[2], ranges)
    spiked = ranges.copy()
    spiked[on2[1]] -= 0.15  # inside the housing cluster: the beam hit the chassis in front
    spiked[on4[-1] + 1] = np.hypot(*NEIGHBOURS[2]) - 0.2  # just beside the housing
    spiked[on4[0] - 3] = np.hypot(*NEIGHBOURS[2]) - 0.12  # another one off the chassis
    spiked[100] = 0.6  # an isolated short return in front of the wall
    spiked[101] = 0.0
    circles = detect_circles(spiked, GEOMETRY, PARAMS)
    assert len(circles) == 3
    rho = sort_by_bearing(circles)[1]
    expected = true_rho(NEIGHBOURS[np.argsort(np.arctan2(NEIGHBOURS[:, 1], NEIGHBOURS[:, 0]))])
    np.testing.assert_allclose(rho, expected, atol=2e-3)


@pytest.mark.parametrize("which", [0, 1, -1])
@pytest.mark.parametrize("short_by", [0.03, 0.05, 0.07])
def test_a_chassis_return_inside_a_housing_cluster_is_outvoted(which, short_by):
    """Returns a few centimetres short stay in the housing's cluster (less than a range jump);
    the fit must follow the housing's own beams, not the spike (with noise, and with as few as
    two good beams left at 1.4 m, a few millimetres is what the geometry allows)."""
    rng = np.random.default_rng(11)
    clean = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    expected = true_rho(NEIGHBOURS[np.argsort(np.arctan2(NEIGHBOURS[:, 1], NEIGHBOURS[:, 0]))])
    errors = []
    for _ in range(10):
        ranges = clean * (1.0 + 0.002 * rng.standard_normal(clean.shape))
        for c in NEIGHBOURS:
            ranges[beams_on(c, clean)[which]] -= short_by
        circles = detect_circles(ranges, GEOMETRY, PARAMS)
        assert len(circles) == 3
        errors.append(sort_by_bearing(circles)[1] - expected)
    errors = np.abs(errors)
    assert errors.max() < 0.02
    assert np.median(errors) < 3e-3


def test_a_partial_scan_does_not_wrap_around():
    inc = math.radians(1.0)
    angle_min = -math.radians(135.0)
    beams = 271
    geo = ScanGeometry(angle_min, inc, beams)
    assert not geo.full_circle
    centers = np.array([(1.0, 0.5), (0.3, -0.9)])
    ranges = S.cast(housings(centers), WALLS, beams=beams, angle_min=angle_min, increment=inc)
    circles = detect_circles(ranges, geo, PARAMS)
    assert len(circles) == 2
    np.testing.assert_allclose(np.sort(circles.rho), np.sort(true_rho(centers)), atol=1e-3)


def test_associate_is_greedy_by_distance_one_to_one_and_gated():
    predicted = np.array([(1.0, 0.0), (1.1, 0.0), (0.0, 2.0)])
    detected = np.array([(1.08, 0.0), (5.0, 5.0), (1.0, 0.05)])
    match = associate(predicted, detected, gate_m=0.3)
    assert match.tolist() == [2, 0, -1]


def perception_for(neighbors, guesses, **kw):
    return Perception(S.config(neighbors=neighbors, guess=guesses, **kw), PARAMS)


def test_association_from_a_rough_guess_maps_each_circle_to_its_robot():
    rng = np.random.default_rng(5)
    truth = {4: (0.3, 1.1), 2: (1.2, -0.2), 3: (1.0, 0.9)}
    neighbors = [4, 2, 3]
    guesses = [tuple(np.array(truth[j]) + rng.uniform(-0.1, 0.1, 2)) for j in neighbors]
    p = perception_for(neighbors, guesses)
    p.update(S.scan(S.cast(housings(truth.values()), WALLS + TABLE)), received_at=10.0)
    obs = p.observe(10.1)
    assert obs.measured.all() and obs.tracked.all()
    for n, j in enumerate(neighbors):
        np.testing.assert_allclose(obs.position[n], truth[j], atol=2e-3)
        assert abs(obs.rho[n] - math.hypot(*truth[j])) < 1e-3
        assert abs(obs.bearing[n] - math.atan2(truth[j][1], truth[j][0])) < 2e-3


def test_tracks_follow_the_robots_own_motion_then_coast_and_get_lost():
    truth = np.array([(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    p = perception_for([2, 3, 4], [tuple(x) for x in truth + 0.05], lost_timeout_s=1.0)
    velocity = np.array([0.5, 0.0])  # this robot drives +x at 0.5 m/s, neighbours stand still
    t = 100.0
    dt = 0.2
    for _ in range(3):  # moving 0.1 m a tick: each neighbour moves -0.1 m in x in the body frame
        p.predict(velocity, dt)
        t += dt
        truth = truth - velocity * dt
        p.update(S.scan(S.cast(housings(truth), WALLS)), received_at=t)
        obs = p.observe(t)
        assert obs.measured.all()
        np.testing.assert_allclose(obs.position, truth, atol=2e-3)
    last_seen = t
    # robot 3 disappears (occluded); it coasts on the robot's own motion
    visible = truth[[0, 2]]
    for _ in range(4):
        p.predict(velocity, dt)
        t += dt
        truth = truth - velocity * dt
        visible = visible - velocity * dt
        p.update(S.scan(S.cast(housings(visible), WALLS)), received_at=t)
        obs = p.observe(t)
        assert obs.measured.tolist() == [True, False, True]
        assert obs.tracked.all()
        np.testing.assert_allclose(obs.position[1], truth[1], atol=2e-3)  # predicted, still right
        np.testing.assert_allclose(obs.rho[1], np.hypot(*obs.position[1]))
    t = last_seen + 1.0 + 1e-6
    p.predict(np.zeros(2), 0.0)
    p.update(S.scan(S.cast(housings(visible), WALLS)), received_at=t)
    obs = p.observe(t)
    assert obs.tracked.tolist() == [True, False, True]
    assert not obs.measured[1]
    # it comes back inside its gate: re-acquired
    p.update(S.scan(S.cast(housings(truth), WALLS)), received_at=t + 0.2)
    obs = p.observe(t + 0.2)
    assert obs.tracked.all() and obs.measured.all()
    np.testing.assert_allclose(obs.position[1], truth[1], atol=2e-3)


def test_a_one_scan_jump_of_a_tracked_neighbour_is_held_back_and_a_lasting_one_confirmed():
    truth = np.array([(1.0, 0.0), (0.0, 1.0)])
    p = perception_for([2, 3], [tuple(x) for x in truth])
    t = 0.0
    for _ in range(3):
        t += 0.2
        p.update(S.scan(S.cast(housings(truth))), received_at=t)
    assert p.observe(t).measured.all()
    glitch = truth + [(-0.05, 0.0), (0.0, 0.0)]  # robot 2 reads 5 cm short for one sweep
    t += 0.2
    p.update(S.scan(S.cast(housings(glitch))), received_at=t)
    obs = p.observe(t)
    assert obs.measured.tolist() == [False, True] and obs.tracked.all()
    np.testing.assert_allclose(obs.position[0], truth[0], atol=2e-3)  # coasting where it was
    t += 0.2
    p.update(S.scan(S.cast(housings(truth))), received_at=t)
    assert p.observe(t).measured.all()
    moved = truth + [(0.2, 0.0), (0.0, 0.0)]  # robot 2 really is somewhere else now
    for expect in (False, True, True):
        t += 0.2
        p.update(S.scan(S.cast(housings(moved))), received_at=t)
        obs = p.observe(t)
        assert obs.measured[0] == expect
    np.testing.assert_allclose(obs.position[0], moved[0], atol=2e-3)


def test_a_circle_outside_every_gate_is_not_taken():
    p = perception_for([2], [(1.0, 0.0)], gate_m=0.3)
    p.update(S.scan(S.cast(housings([(1.0, 0.5)]))), received_at=1.0)
    obs = p.observe(1.0)
    assert not obs.measured[0] and not obs.tracked[0]
    np.testing.assert_allclose(obs.position[0], (1.0, 0.0))


def test_an_ideal_range_bearing_sensor_is_mapped_by_id():
    p = perception_for([2, 3, 4], [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    msg = S.range_bearing(1, [4, 9, 2], [(0.1, 1.3), (3.0, 3.0), (1.4, -0.1)])  # 9 is no neighbour
    p.update(msg, received_at=2.0)
    obs = p.observe(2.0)
    assert obs.measured.tolist() == [True, False, True]
    np.testing.assert_allclose(obs.position[[0, 2]], [(1.4, -0.1), (0.1, 1.3)], atol=1e-6)
    np.testing.assert_allclose(obs.rho[[0, 2]], [math.hypot(1.4, -0.1), math.hypot(0.1, 1.3)], rtol=1e-6)


def test_bad_layouts_and_parameters_are_refused_with_the_value():
    with pytest.raises(ValueError, match="angle_increment"):
        ScanGeometry(0.0, 0.0, 360)
    with pytest.raises(ValueError, match="sensor_radius_m"):
        PerceptionParams(sensor_radius_m=0.0)
    with pytest.raises(ValueError, match=r"expected \(360,\)"):
        detect_circles(np.zeros(10), GEOMETRY, PARAMS)


def test_neighbours_moving_with_the_robot_stay_measured_scan_after_scan():
    """A formation translating as one body: the relative positions stay put while the robot's
    own command says it moves; the tracks learn the neighbours' velocity and keep measuring."""
    truth = np.array([(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    p = perception_for([2, 3, 4], [tuple(x) for x in truth + 0.03])
    velocity = np.array([0.15, 0.1])  # the robot and its neighbours all move like this
    t, dt = 0.0, 0.2
    measured = []
    for i in range(25):
        p.predict(velocity, dt)
        t += dt
        p.update(S.scan(S.cast(housings(truth), WALLS)), received_at=t)
        obs = p.observe(t)
        measured.append(bool(obs.measured.all()))
        if i >= 5:
            np.testing.assert_allclose(obs.position, truth, atol=3e-3)
    assert all(measured[5:]), measured  # once the neighbours' velocity is learnt
    np.testing.assert_allclose(p._neighbor_velocity, np.tile(velocity, (3, 1)), atol=0.01)


def paper_perception(neighbors, guesses):
    cfg = msgspec.structs.replace(S.config(neighbors=neighbors, guess=guesses), perception="paper")
    return Perception(cfg, PARAMS)


def test_paper_mode_reads_the_nearest_return_on_the_housing_plus_its_radius():
    ranges = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    p = paper_perception([2, 3, 4], NEIGHBOURS + 0.02)
    p.update(S.scan(ranges), 0.0)
    obs = p.observe(0.0)
    assert obs.measured.all()
    # the nearest return on a housing comes from the beam nearest its centre line, and a beam
    # off that line meets the circle farther away: long by about a millimetre at most
    long_by = obs.rho - true_rho(NEIGHBOURS)
    assert np.all(long_by >= -1e-6) and np.all(long_by <= 2.5e-3)


def test_paper_mode_takes_a_chassis_spike_as_it_is():
    ranges = S.cast(housings(NEIGHBOURS), WALLS + TABLE)
    b = beams_on(NEIGHBOURS[0], ranges)[1]
    spiked = ranges.copy()
    spiked[b] -= 0.05  # a beam aimed at robot 2's housing hit its chassis in front of it
    p = paper_perception([2, 3, 4], NEIGHBOURS)
    p.update(S.scan(spiked), 0.0)
    rho = p.observe(0.0).rho
    np.testing.assert_allclose(rho[0], spiked[b] + S.RADIUS, atol=1e-6)
    robust = perception_for([2, 3, 4], NEIGHBOURS)
    robust.update(S.scan(spiked), 0.0)
    assert abs(robust.observe(0.0).rho[0] - true_rho(NEIGHBOURS)[0]) < 2e-3
