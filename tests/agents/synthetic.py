"""Synthetic scans from geometry, independent of the world's ray caster.

Every beam is intersected analytically with circles (ray/circle: the smaller positive root of
``|t u - c|^2 = R^2``) and with line segments (walls, rectangle sides). Positions are in the
scanning robot's body frame [m]; beam ``b`` points at ``angle_min + b * increment`` [rad].
"""

from __future__ import annotations

import math

import numpy as np

from phalanx.agents.inputs import LidarSweep, RangeBearingReading, scan_input
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import RangeBearing, Scan, pack_f32

BEAMS = 360
INCREMENT = 2 * math.pi / BEAMS
ANGLE_MIN = -math.pi
RADIUS = 0.035


def beam_angles(beams: int = BEAMS, angle_min: float = ANGLE_MIN, increment: float = INCREMENT) -> np.ndarray:
    return angle_min + increment * np.arange(beams)


def rectangle(center, size, angle_rad: float = 0.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four sides of a rectangle as segments."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    hx, hy = size[0] / 2, size[1] / 2
    half = ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    corners = [np.array(center) + np.array([c * x - s * y, s * x + c * y]) for x, y in half]
    return [(corners[i], corners[(i + 1) % 4]) for i in range(4)]


def cast(
    circles=(),
    segments=(),
    beams: int = BEAMS,
    angle_min: float = ANGLE_MIN,
    increment: float = INCREMENT,
    max_range: float = 6.0,
) -> np.ndarray:
    """Ranges (beams,) [m] from the origin; 0.0 where nothing is hit within ``max_range``."""
    a = beam_angles(beams, angle_min, increment)
    u = np.column_stack((np.cos(a), np.sin(a)))
    best = np.full(beams, np.inf)
    for center, radius in circles:
        c = np.asarray(center, dtype=float)
        proj = u @ c
        disc = radius**2 - (c @ c - proj**2)
        hit = disc >= 0
        t = proj - np.sqrt(np.where(hit, disc, 0.0))
        t = np.where(hit & (t > 0), t, np.inf)
        best = np.minimum(best, t)
    for p, q in segments:
        p = np.asarray(p, dtype=float)
        e = np.asarray(q, dtype=float) - p
        # t u = p + s e  ->  [u, -e] [t, s]^T = p
        det = -u[:, 0] * e[1] + u[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-p[0] * e[1] + p[1] * e[0]) / det
            s = (u[:, 0] * p[1] - u[:, 1] * p[0]) / det
        ok = (np.abs(det) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
        best = np.minimum(best, np.where(ok, t, np.inf))
    return np.where(best <= max_range, best, 0.0)


def scan_message(
    ranges, robot: int = 1, seq: int = 0, stamp: float = 0.0, angle_min: float = ANGLE_MIN, increment: float = INCREMENT
) -> Scan:
    return Scan(
        robot=robot,
        seq=seq,
        stamp=stamp,
        angle_min=angle_min,
        angle_increment=increment,
        sweep_period=0.2,
        ranges=pack_f32(ranges),
    )


def scan(ranges, **kw) -> LidarSweep:
    """What the agent is handed for that scan, as its transport decodes it."""
    return scan_input(scan_message(ranges, **kw))


def range_bearing(robot: int, neighbors, positions, seq: int = 0) -> RangeBearingReading:
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    return scan_input(
        RangeBearing(
            robot=robot,
            seq=seq,
            stamp=0.0,
            neighbors=list(neighbors),
            ranges=pack_f32(np.hypot(p[:, 0], p[:, 1])),
            bearings=pack_f32(np.arctan2(p[:, 1], p[:, 0])),
        )
    )


def config(
    neighbors=(2, 3, 4),
    guess=((1.0, 0.0), (1.0, 1.0), (0.0, 1.0)),
    distances=None,
    estimates=None,
    kappa: float = 1.0,
    c: float = 1.0,
    robot: int = 1,
    sensor: str = "lidar",
    lost_timeout_s: float = 2.0,
    gate_m: float = 0.3,
    **extra,
) -> AgentConfig:
    k = len(neighbors)
    g = [tuple(map(float, x)) for x in guess]
    d = [math.hypot(*x) for x in g] if distances is None else list(distances)
    return AgentConfig(
        fleet="test",
        robot=robot,
        neighbors=list(neighbors),
        edges=[(robot, j) for j in neighbors],
        distances_m=d,
        estimates=list(estimates) if estimates is not None else [False] * k,
        guess_m=g,
        kappa=kappa,
        c=c,
        rate_hz=5.0,
        clock_offset_s=0.0,
        clock_skew=0.0,
        clock_jitter_s=0.0,
        tick_phase_s=0.0,
        lost_timeout_s=lost_timeout_s,
        gate_m=gate_m,
        sensor=sensor,
        sensor_radius_m=RADIUS,
        max_range_m=6.0,
        seed=7,
        **extra,
    )
