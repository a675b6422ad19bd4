"""Each robot's sigma bound (``AgentConfig.max_sigma_m_s``, what it clamps the operator's sigma
to) against the sigmas of motions at the limits, computed from a fresh motion basis of the fleet:
every robot's bound (from its own basis, ``core.motion.robot_motion_basis``) holds for its own
sigmas and is not loose."""

from __future__ import annotations

import math

import numpy as np

from phalanx import api
from phalanx.core.motion import motion_basis
from phalanx.scenario.agent_config import agent_config


def test_every_robots_sigma_bound_holds_for_motions_at_the_limits_and_is_tight():
    scn = api.load("paper_static_calibrated", {"formation.shape": "lattice", "formation.robots": 16})
    basis = motion_basis(scn.edge_index(), scn.shape_positions())
    lim = scn.limits
    rng = np.random.default_rng(4)
    for robot in scn.robots:
        bound = agent_config(scn, robot.id).max_sigma_m_s
        worst = 0.0
        for _ in range(400):
            heading = rng.uniform(-math.pi, math.pi)
            v = lim.max_speed_m_s * rng.uniform(0.0, 1.0) ** 0.25
            omega = math.radians(lim.max_rotation_deg_s) * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)
            rate = lim.max_scale_rate * rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 1.0)
            sigma = basis.sigmas(
                robot.id - 1, v * math.cos(heading), v * math.sin(heading), lim.max_scale * omega, rate
            )
            worst = max(worst, float(np.linalg.norm(sigma)))
        assert bound is not None and worst <= bound, f"robot {robot.id}: |sigma| {worst} beyond its bound {bound}"
        assert worst > 0.5 * bound, f"robot {robot.id}: bound {bound} is loose (largest |sigma| seen {worst})"
