"""Why a robot may control at most two edges: the paper's square with two acyclic assignments.

Runs the law of DESIGN.md centrally (exact relative positions, biased ranges, estimators on)
from the desired shape until it settles, for (a) the assignment Phalanx picks and (b) the
acyclic assignment in which robot 4 controls all three of its edges, over random millimetre
biases. Prints the final shape error and the estimate errors of each.

    python experiments/assignment_rule.py
"""

from __future__ import annotations

import numpy as np
from pure_law import biased_edges

from phalanx.core import assignment, control, graph, shapes


def settle(shape, est, bias, steps=2000, dt=0.1):
    e = shape.edges
    b = biased_edges(e, est, bias)
    offsets, estimator, reading_offset = b.offsets, b.estimator, b.reading_offset
    p = shape.positions.copy()
    mu = np.zeros(len(e))
    for _ in range(steps):
        u = control.stacked_velocity(e, p, shape.distances, range_offsets=offsets, muhat=mu, estimator=estimator)
        mu = control.estimator_step(mu, graph.edge_lengths(e, p) + reading_offset, shape.distances, 1.0, 1.0, dt)
        p = p + dt * u
    # what the controlling ends' own sensors define: the controller of edge k keeps d_k as it
    # reads it, so the best reachable true length is d_k - b_controller; measure beyond that
    controller_offset = np.where(est.all(axis=1), 0.0, b.other_offset)
    shape_error = np.max(np.abs(graph.edge_lengths(e, p) - (shape.distances - controller_offset)))
    speed = np.max(
        np.linalg.norm(
            control.stacked_velocity(e, p, shape.distances, range_offsets=offsets, muhat=mu, estimator=estimator),
            axis=1,
        )
    )
    mu_error = np.max(np.abs(mu - b.mu_true))
    return shape_error, mu_error, speed


def main() -> None:
    s = shapes.square()
    valid = assignment.auto_assignment(s.edges, s.positions)
    robot4_controls_three = np.array([[True, False]] * 5)  # heads of 2-4, 1-4, 3-4 are all robot 4
    rng = np.random.default_rng(0)
    rows = {"phalanx (valid)": [], "robot 4 controls 3 (acyclic)": []}
    for _ in range(10):
        bias = rng.uniform(-0.006, 0.006, size=4)
        rows["phalanx (valid)"].append(settle(s, valid, bias))
        rows["robot 4 controls 3 (acyclic)"].append(settle(s, robot4_controls_three, bias))
    print("paper square, 10 draws of biases uniform(+-6 mm), kappa = c = 1, 200 s")
    print(f"{'assignment':32s} {'shape error* [mm]':>22s} {'|muhat - mu| [mm]':>22s} {'max speed [mm/s]':>18s}")
    for name, vals in rows.items():
        v = np.array(vals) * 1000
        print(
            f"{name:32s} {np.median(v[:, 0]):8.2f} (max {v[:, 0].max():6.2f}) {np.median(v[:, 1]):8.2f} (max {v[:, 1].max():6.2f}) {np.max(v[:, 2]):12.4f}"
        )

    print("* beyond what the controlling robots' own biases define (|D_k - (d_k - b_controller)|)")


if __name__ == "__main__":
    main()
