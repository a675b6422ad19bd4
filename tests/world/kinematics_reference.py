"""Vectorised reference forms of the world's kinematics, for tests only.

The world integrates one robot at a time with the scalar :func:`phalanx.world.kinematics.command_velocity`;
these array forms, written independently, are what tests check it (and the agents' friction
compensator) against.
"""

from __future__ import annotations

import numpy as np

from phalanx.world.kinematics import tick_at_or_before


def rotation(headings) -> np.ndarray:
    """Rotation matrices ``R(h)`` (n, 2, 2) from body frame to world frame, for headings (n,) [rad]."""
    h = np.asarray(headings, dtype=float).reshape(-1)
    c, s = np.cos(h), np.sin(h)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def body_to_world(u_body, headings) -> np.ndarray:
    """Velocities (n, 2) [m/s; body frame] rotated into the world frame (n, 2) [m/s; world frame]."""
    u = np.asarray(u_body, dtype=float).reshape(-1, 2)
    h = np.asarray(headings, dtype=float).reshape(-1)
    if len(u) != len(h):
        raise ValueError(f"{len(u)} velocities for {len(h)} headings; give one heading per robot")
    c, s = np.cos(h), np.sin(h)
    out = np.empty_like(u)
    out[:, 0] = c * u[:, 0] - s * u[:, 1]
    out[:, 1] = s * u[:, 0] + c * u[:, 1]
    return out


def world_to_body(v_world, headings) -> np.ndarray:
    """Vectors (n, 2) [world frame] expressed in each robot's body frame (n, 2)."""
    v = np.asarray(v_world, dtype=float).reshape(-1, 2)
    h = np.asarray(headings, dtype=float).reshape(-1)
    c, s = np.cos(h), np.sin(h)
    out = np.empty_like(v)
    out[:, 0] = c * v[:, 0] + s * v[:, 1]
    out[:, 1] = c * v[:, 1] - s * v[:, 0]
    return out


def actuate(u_body, max_speed: float, deadzone: float) -> np.ndarray:
    """What the wheels do with commanded velocities ``u_body`` (n, 2) [m/s; body frame].

    A command whose speed (norm) is below ``deadzone`` [m/s] does not move the robot (floor
    friction: the paper's robots could not track below about 1.5 cm/s). A command faster than
    ``max_speed`` [m/s] is scaled down to that speed, keeping its direction. Returns (n, 2)
    [m/s; body frame].
    """
    if not max_speed > 0:
        raise ValueError(f"max_speed {max_speed!r} must be greater than zero [m/s]")
    if not deadzone >= 0:
        raise ValueError(f"deadzone {deadzone!r} must be zero or more [m/s]")
    u = np.asarray(u_body, dtype=float).reshape(-1, 2)
    speed = np.hypot(u[:, 0], u[:, 1])
    gain = np.minimum(1.0, max_speed / np.maximum(speed, 1e-300))
    gain[speed < deadzone] = 0.0
    return u * gain[:, None]


def latch_tick(t_applied: float, rate_hz: float) -> int:
    """The first physics tick strictly after ``t_applied`` [s]: where a command applied then takes effect."""
    return tick_at_or_before(t_applied, rate_hz) + 1
