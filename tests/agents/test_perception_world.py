"""Perception against the world's own swept LIDAR: biases, scale errors, noise and chassis spikes.

A static fleet (no commands): every robot's measured centre distance must match its neighbour's
true distance read through its own sensor, ``true * (1 + scale_error) + bias``, to about a
millimetre, with chassis spikes (raised here to 5 % of the beams that cross a chassis) neither
stealing a track nor biasing the range, except in the rare sweep where most of a housing's
beams return from the chassis in front of it.
"""

import numpy as np

from phalanx.agents.inputs import scan_input
from phalanx.agents.tracker import Perception
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.world.model import World

SCENARIO = """
fleet = "perception"
seed = 3
sensor = "lidar"
[formation]
shape = "square"
side_m = 1.0
[randomize]
position_spread_m = 0.08
guess_error_m = 0.1
range_bias_m = 0.006
[world.lidar]
outlier_probability = 0.05
[[obstacles]]
type = "wall"
start_m = [-2.0, -1.2]
end_m = [3.0, -1.2]
[[obstacles]]
type = "rectangle"
center_m = [2.0, 0.5]
size_m = [0.8, 0.5]
angle_deg = 20.0
"""


def test_ranges_from_the_worlds_lidar_match_each_robots_biased_truth():
    scenario = resolve(parse_scenario_file(SCENARIO))
    world = World(scenario, np.random.default_rng(1))
    ids = [r.id for r in scenario.robots]
    configs = {i: agent_config(scenario, i) for i in ids}
    perception = {i: Perception(configs[i]) for i in ids}
    errors, measured, total = [], 0, 0
    for _ in range(120):  # 30 sweeps of each robot
        t = world.next_scan_time()
        for scan in world.advance(t):
            i = scan.robot
            p = perception[i]
            p.update(scan_input(scan), received_at=t)
            obs = p.observe(t)
            me = scenario.robots[i - 1]
            for n, j in enumerate(configs[i].neighbors):
                total += 1
                if not obs.measured[n]:
                    continue
                measured += 1
                true = np.linalg.norm(world.positions[j - 1] - world.positions[i - 1])
                errors.append(obs.rho[n] - (true * (1 + me.range_scale_error) + me.range_bias_m))
    errors = np.abs(errors)
    assert measured >= 0.95 * total
    assert np.median(errors) < 1.5e-3
    assert np.percentile(errors, 99) < 8e-3
    assert np.mean(errors > 0.01) < 0.01  # when most of a housing's beams hit the chassis instead
    assert errors.max() < 0.1  # no track ever jumps to an obstacle or to another robot
