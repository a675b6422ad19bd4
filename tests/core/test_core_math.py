"""The core math held against independent computations."""

import ast
import pathlib

import numpy as np
import pytest

from phalanx.core import assignment, control, graph, motion, rigidity, shapes
from phalanx.errors import AssignmentError, ShapeError


def test_incidence_matrix_of_the_paper_square():
    s = shapes.square()
    B = graph.incidence_matrix(s.edges, s.n)
    paper = np.array(
        [
            [1, 0, 0, 1, 0],
            [-1, 1, 1, 0, 0],
            [0, -1, 0, 0, 1],
            [0, 0, -1, -1, -1],
        ]
    )
    np.testing.assert_array_equal(B, paper)


def test_relative_positions_are_the_kronecker_product():
    rng = np.random.default_rng(0)
    s = shapes.square()
    p = rng.normal(size=(4, 2))
    B = graph.incidence_matrix(s.edges, 4)
    z = np.kron(B.T, np.eye(2)) @ p.reshape(-1)
    np.testing.assert_allclose(graph.relative_positions(s.edges, p).reshape(-1), z)


@pytest.mark.parametrize("seed", range(5))
def test_control_law_is_the_negative_gradient_of_the_potential(seed):
    rng = np.random.default_rng(seed)
    s = shapes.lattice(7)
    p = s.positions + rng.normal(scale=0.2, size=s.positions.shape)
    d = s.distances
    u = control.stacked_velocity(s.edges, p, d)
    grad = np.zeros_like(p)
    h = 1e-6
    for i in range(len(p)):
        for a in range(2):
            dp = np.zeros_like(p)
            dp[i, a] = h
            grad[i, a] = (control.potential(s.edges, p + dp, d) - control.potential(s.edges, p - dp, d)) / (2 * h)
    np.testing.assert_allclose(u, -grad, atol=1e-7)


def test_robot_velocity_matches_the_stacked_law_in_each_robot_frame():
    rng = np.random.default_rng(3)
    s = shapes.square()
    p = s.positions + rng.normal(scale=0.1, size=(4, 2))
    d = s.distances
    u_world = control.stacked_velocity(s.edges, p, d, kappa=1.7)
    for i in range(4):
        heading = rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
        ks = graph.neighbors(s.edges, 4)[i]
        others = [graph.other_end(s.edges, k, i) for k in ks]
        rel_body = (p[others] - p[i]) @ R  # neighbour positions in i's frame (R^T x)
        rho = np.linalg.norm(rel_body, axis=1)
        zhat = -rel_body / rho[:, None]
        u_body = control.robot_velocity(
            zhat, rho, d[ks], 1.0, np.zeros(len(ks)), np.zeros(len(ks), bool), np.zeros(len(ks)), 1.7
        )
        np.testing.assert_allclose(R @ u_body, u_world[i], atol=1e-12)


def test_estimator_converges_to_the_range_discrepancy():
    mu = 0.0
    for _ in range(200):
        mu = control.estimator_step(mu, rho=1.006, d=1.0, scale=1.0, c=1.0, dt=0.2)
    assert mu == pytest.approx(0.006, abs=1e-9)
    # the exact update equals the ODE solution for a held measurement
    assert control.estimator_step(0.0, 1.01, 1.0, 1.0, c=2.0, dt=0.3) == pytest.approx(0.01 * (1 - np.exp(-0.6)))


def test_calibrated_equilibrium_with_biases_holds_the_shape():
    """With the estimators converged, the true shape is an equilibrium of the biased law."""
    s = shapes.square()
    est = assignment.auto_assignment(s.edges, s.positions)
    bias = np.array([0.004, -0.003, 0.006, -0.005])
    e = s.edges
    offsets = np.column_stack([bias[e[:, 0]], bias[e[:, 1]]])
    estimator = np.where(est[:, 0], e[:, 0], e[:, 1])
    # at the desired shape plus controller offsets: the controlling end reads d exactly when its
    # true distance is d - its bias; simulate the closed loop centrally instead
    p = s.positions.copy()
    mu = np.zeros(len(e))
    dt = 0.1
    for _ in range(4000):
        u = control.stacked_velocity(e, p, s.distances, range_offsets=offsets, muhat=mu, estimator=estimator)
        lengths = graph.edge_lengths(e, p)
        reading = lengths + np.where(est[:, 0], offsets[:, 0], offsets[:, 1])
        mu = control.estimator_step(mu, reading, s.distances, 1.0, 1.0, dt)
        p = p + dt * u
    final_u = control.stacked_velocity(e, p, s.distances, range_offsets=offsets, muhat=mu, estimator=estimator)
    assert np.max(np.abs(final_u)) < 1e-9
    controller_bias = np.where(est[:, 0], bias[e[:, 1]], bias[e[:, 0]])
    estimator_bias = np.where(est[:, 0], bias[e[:, 0]], bias[e[:, 1]])
    np.testing.assert_allclose(mu, estimator_bias - controller_bias, atol=1e-9)


def _random_rigid_framework(rng, n):
    p = rng.uniform(-2, 2, size=(n, 2))
    iu, ju = np.triu_indices(n, 1)
    edges = np.column_stack([iu, ju])
    return p, edges


@pytest.mark.parametrize("seed", range(6))
def test_sigmas_reproduce_rigid_body_and_scaling_velocities(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 8))
    p, edges = _random_rigid_framework(rng, n)
    basis = motion.motion_basis(edges, p)
    vx, vy, omega, rate = rng.normal(size=4)
    c = p.mean(axis=0)
    for i in range(n):
        sig = basis.sigmas(i, vx, vy, omega, rate)
        ks = basis.edge_index[i]
        others = [graph.other_end(edges, k, i) for k in ks]
        z = p[i] - p[others]
        v = (sig[:, None] * z / np.linalg.norm(z, axis=1)[:, None]).sum(axis=0)
        r = p[i] - c
        expected = np.array([vx, vy]) + omega * np.array([-r[1], r[0]]) + rate * r
        np.testing.assert_allclose(v, expected, atol=1e-10)


def test_sigmas_are_minimum_norm():
    rng = np.random.default_rng(11)
    p, edges = _random_rigid_framework(rng, 5)
    basis = motion.motion_basis(edges, p)
    sig = basis.sigmas(0, 0.3, -0.1, 0.2, 0.0)
    ks = basis.edge_index[0]
    others = [graph.other_end(edges, k, 0) for k in ks]
    z = p[0] - p[others]
    Z = (z / np.linalg.norm(z, axis=1)[:, None]).T
    null = np.linalg.svd(Z)[2][2:]
    # any other solution sig + N a is longer
    for a in rng.normal(size=(10, len(null))):
        assert np.linalg.norm(sig) <= np.linalg.norm(sig + a @ null) + 1e-12


@pytest.mark.parametrize("seed", range(20))
def test_rigidity_check_agrees_with_a_rank_computation(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    p = rng.uniform(-1, 1, size=(n, 2))
    iu, ju = np.triu_indices(n, 1)
    keep = rng.random(len(iu)) < 0.6
    edges = np.column_stack([iu[keep], ju[keep]])
    if len(edges) == 0:
        return

    # independent: rank of the Jacobian of squared lengths by finite differences
    def lengths2(x):
        q = x.reshape(n, 2)
        return np.sum((q[edges[:, 0]] - q[edges[:, 1]]) ** 2, axis=1)

    J = np.zeros((len(edges), 2 * n))
    h = 1e-6
    for c in range(2 * n):
        dx = np.zeros(2 * n)
        dx[c] = h
        J[:, c] = (lengths2(p.reshape(-1) + dx) - lengths2(p.reshape(-1) - dx)) / (2 * h)
    expected = np.linalg.matrix_rank(J, tol=1e-6) == 2 * n - 3
    assert rigidity.is_infinitesimally_rigid(edges, p) == expected


def test_named_shapes_are_infinitesimally_rigid():
    for s in [
        shapes.square(),
        shapes.triangle(),
        shapes.polygon(5),
        shapes.polygon(12),
        shapes.lattice(2),
        shapes.lattice(16),
        shapes.lattice(64),
    ]:
        assert rigidity.is_infinitesimally_rigid(s.edges, s.positions), s.name
        np.testing.assert_allclose(s.positions.mean(axis=0), 0, atol=1e-12)


def test_square_without_diagonal_and_collinear_points_are_not_rigid():
    s = shapes.square()
    no_diag = s.edges[[0, 1, 3, 4]]
    assert not rigidity.is_infinitesimally_rigid(no_diag, s.positions)
    line = np.array([[0.0, 0], [1, 0], [2, 0]])
    assert not rigidity.is_infinitesimally_rigid([[0, 1], [1, 2], [0, 2]], line)
    with pytest.raises(ShapeError, match="not infinitesimally rigid"):
        shapes.check_rigid(shapes.from_coordinates(s.positions, no_diag))


def test_realize_recovers_a_shape_from_its_distances():
    s = shapes.polygon(6)
    p = shapes.realize(s.edges, s.distances, s.n, np.random.default_rng(0))
    np.testing.assert_allclose(graph.edge_lengths(s.edges, p), s.distances, atol=1e-8)


def test_validator_rejects_robot_4_controlling_all_three_of_its_edges():
    s = shapes.square()
    # edges 1-2, 2-3, 2-4, 1-4, 3-4; robot 4 (the head of the last three) estimates none of them
    est = np.array([[True, False], [True, False], [True, False], [True, False], [True, False]])
    assert (
        assignment._find_cycle(  # the estimator graph itself is acyclic: the paper's rule passes
            [(int(a), int(b), k) for k, (a, b) in enumerate(s.edges)], 4
        )
        is None
    )
    with pytest.raises(AssignmentError, match=r"robot 4 controls 3 edges \(2-4, 1-4, 3-4\)"):
        assignment.validate_assignment(s.edges, s.positions, est)


def test_validator_rejects_a_loop():
    t = shapes.triangle()
    # 1 estimates 1-2, 2 estimates 2-3, 3 estimates 1-3: loop 1->2->3->1
    est = np.array([[True, False], [True, False], [False, True]])
    with pytest.raises(AssignmentError, match="loop"):
        assignment.validate_assignment(t.edges, t.positions, est)


def test_auto_assignment_is_leader_first_follower_followers():
    s = shapes.square()
    est = assignment.auto_assignment(s.edges, s.positions)
    counts = sorted(len(c) for c in assignment.controlled_edges(s.edges, est, 4))
    assert counts == [0, 1, 2, 2]
    assignment.validate_assignment(s.edges, s.positions, est)


def test_auto_assignment_on_redundant_lattice_estimates_extra_edges_at_both_ends():
    s = shapes.lattice(9)
    est = assignment.auto_assignment(s.edges, s.positions)
    single = int(np.sum(est.sum(axis=1) == 1))
    both = int(np.sum(est.sum(axis=1) == 2))
    assert single == 2 * 9 - 3
    assert both == len(s.edges) - single
    assert max(len(c) for c in assignment.controlled_edges(s.edges, est, 9)) <= 2


def test_auto_assignment_errors_when_no_order_exists():
    # K_{3,3} is minimally rigid but has no leader/follower (Henneberg type-I) order
    p = np.array([[0, 0], [1, 0.2], [2.1, 0], [0.1, 1], [1.2, 1.3], [2, 0.9]])
    edges = [(a, b) for a in range(3) for b in range(3, 6)]
    assert rigidity.is_infinitesimally_rigid(edges, p)
    with pytest.raises(AssignmentError, match="admits no valid estimator assignment"):
        assignment.auto_assignment(edges, p)


def test_core_imports_nothing_impure():
    allowed = {"numpy", "math", "dataclasses", "typing", "__future__", "phalanx"}
    for path in pathlib.Path(__file__).resolve().parents[2].joinpath("phalanx", "core").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                root = name.split(".")[0]
                assert root in allowed, f"{path.name} imports {name}"
                if root == "phalanx":
                    assert name.startswith(("phalanx.core", "phalanx.errors")), f"{path.name} imports {name}"
