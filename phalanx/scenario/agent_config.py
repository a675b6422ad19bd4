"""All a robot may know: :class:`AgentConfig`, derived from a resolved scenario by
:func:`agent_config`. The one scenario module agent code imports; it loads only the shared
tables (``base``, ``limits``, ``network``, ``port``), never the file's schema, parser or resolver."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

import numpy as np

from phalanx.core.motion import robot_motion_basis
from phalanx.errors import ScenarioError
from phalanx.scenario.base import Spec, Vec2
from phalanx.scenario.limits import LimitsSpec
from phalanx.scenario.network import NetworkSpec
from phalanx.scenario.port import PortSpec, port_for_robot

if TYPE_CHECKING:
    from phalanx.scenario.schema import Scenario


class AgentConfig(Spec, frozen=True):
    """Everything robot ``robot`` may know: nothing of other robots' truth.

    Per-neighbour lists follow ``neighbors`` (robot ids): desired distance at scale 1 [m],
    whether it estimates the edge, the a-priori guess [m; its body frame], and its sign
    convention ``edges`` (tail, head) for reports.
    """

    fleet: str
    robot: int
    neighbors: list[int]
    edges: list[tuple[int, int]]
    distances_m: list[float]
    estimates: list[bool]
    guess_m: list[Vec2]
    kappa: float
    c: float
    rate_hz: float
    clock_offset_s: float
    clock_skew: float
    clock_jitter_s: float
    tick_phase_s: float
    lost_timeout_s: float
    gate_m: float
    sensor: Literal["lidar", "ideal"]
    sensor_radius_m: float
    max_range_m: float
    seed: int
    friction_compensation_m_s: float = 0.0
    friction_pulse_min_s: float = 0.02
    operator_lease_s: float = 2.0
    limits: LimitsSpec = LimitsSpec()
    max_sigma_m_s: float | None = None
    max_motion_m_s: float | None = None
    perception: Literal["robust", "paper"] = "robust"
    port: PortSpec = PortSpec()
    network: NetworkSpec | None = None


def max_sigma_norm(scenario: Scenario, robot: int) -> float:
    """The largest ``|sigma|`` [m/s] robot ``robot`` can be given within ``scenario.limits``.

    ``sigma = B_t (vx, vy) + s omega b_r + s' b_s`` (:mod:`phalanx.core.motion`), so
    ``|sigma| <= |B_t| v_max + s_max |b_r| omega_max + s'_max |b_s|``, plus 2 % for the float32
    rounding on the wire. What a robot clamps its sigma to.
    """
    lim = scenario.limits
    b = robot_motion_basis(scenario.edge_index(), scenario.shape_positions(), robot - 1)
    bound = (
        np.linalg.norm(b[:, :2], 2) * lim.max_speed_m_s
        + lim.max_scale * np.linalg.norm(b[:, 2]) * math.radians(lim.max_rotation_deg_s)
        + lim.max_scale_rate * np.linalg.norm(b[:, 3])
    )
    return float(bound * 1.02 + 1e-6)


def max_motion_speed(scenario: Scenario, robot: int) -> float:
    """The fastest robot ``robot`` moves at the desired shape under ``scenario.limits`` [m/s]:
    ``v_max + (s_max omega_max + s'_max) |r_i|`` with ``r_i`` its offset from the centroid at
    scale 1, plus 5 %. What a robot clamps the operator's part of its command (``sum sigma zhat``) to."""
    lim = scenario.limits
    p = scenario.shape_positions()
    r = float(np.linalg.norm(p[robot - 1] - p.mean(axis=0)))
    v = lim.max_speed_m_s + (lim.max_scale * math.radians(lim.max_rotation_deg_s) + lim.max_scale_rate) * r
    return float(v * 1.05 + 1e-6)


def agent_software(scenario: Scenario) -> tuple[Literal["robust", "paper"], float]:
    """``(perception mode, friction compensation breakaway speed [m/s])`` of the scenario's robots.

    Explicit ``agent`` fields win; otherwise the profile decides: ``"phalanx"`` compensates at
    the platform's own breakaway speed (``world.friction_deadzone_m_s``: a robot knows its base,
    and a base without friction gets no compensation) on the dead-zone base, and not at all on
    the PI base, whose wheel-speed loop already executes commands under the breakaway;
    ``"paper"`` sends plain commands.
    """
    a = scenario.agent
    perception: Literal["robust", "paper"] = a.perception or ("paper" if a.profile == "paper" else "robust")
    if a.friction_compensation_m_s is not None:
        breakaway = a.friction_compensation_m_s
    else:
        compensates = a.profile == "phalanx" and scenario.world.base == "deadzone"
        breakaway = scenario.world.friction_deadzone_m_s if compensates else 0.0
    return perception, float(breakaway)


def agent_config(scenario: Scenario, robot: int) -> AgentConfig:
    """The private configuration of robot ``robot`` (id), derived from a resolved scenario."""
    ids = [r.id for r in scenario.robots]
    if robot not in ids:
        raise ScenarioError("--id", f"robot {robot} is not in the fleet (robots 1-{len(ids)}); pick one of them")
    r = scenario.robots[robot - 1]
    perception, breakaway = agent_software(scenario)
    dist, est, edges = [], [], []
    mine: dict[int, list[int]] = {}  # neighbour -> its edges with this robot, in edge order (one pass)
    for k, (a, b) in enumerate(scenario.edges):
        if a == robot or b == robot:
            mine.setdefault(b if a == robot else a, []).append(k)
    for j in r.neighbors:
        for k in mine.get(j, []):
            a, b = scenario.edges[k]
            dist.append(scenario.distances_m[k])
            est.append(scenario.estimates[k][0 if a == robot else 1])
            edges.append((a, b))
    return AgentConfig(
        fleet=scenario.fleet,
        robot=robot,
        neighbors=list(r.neighbors),
        edges=edges,
        distances_m=dist,
        estimates=est,
        guess_m=list(r.guess_m),
        kappa=scenario.gains.kappa,
        c=scenario.gains.c,
        rate_hz=r.rate_hz,
        clock_offset_s=r.clock_offset_s,
        clock_skew=r.clock_skew,
        clock_jitter_s=r.clock_jitter_s,
        tick_phase_s=r.tick_phase_s,
        lost_timeout_s=scenario.agent.lost_timeout_s,
        gate_m=scenario.agent.gate_m,
        friction_compensation_m_s=breakaway,
        friction_pulse_min_s=scenario.agent.friction_pulse_min_s,
        perception=perception,
        operator_lease_s=scenario.agent.operator_lease_s,
        limits=scenario.limits,
        max_sigma_m_s=max_sigma_norm(scenario, robot),
        max_motion_m_s=max_motion_speed(scenario, robot),
        sensor=scenario.sensor,
        sensor_radius_m=scenario.world.body.sensor_radius_m,
        max_range_m=scenario.world.lidar.max_range_m,
        seed=scenario.seed * 1000 + robot,
        port=port_for_robot(scenario.port, robot),
        network=scenario.network,
    )
