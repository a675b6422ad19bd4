"""Kinematics of omnidirectional robots on a fixed physics grid: pure functions, state in/out.

Each robot ``i`` is a point ``p_i`` [m; world frame] with a fixed heading ``h_i`` [rad; world
frame]. It is commanded in its own body frame, ``u_i`` [m/s; body frame], and moves with
``p_i' = R(h_i) u_i`` [m/s; world frame].

Time is a grid of physics ticks ``k = 0, 1, 2, ...`` at ``t_k = k / rate`` [s; world clock].
A velocity is *latched* at a tick and held (zero-order hold) until the next latch, so motion is
piecewise linear in time with corners on ticks only. Between events the velocity is constant,
so positions on any set of ticks follow in closed form from the last latch (:class:`Motion`):

    p(t_k) = anchor + v * (min(k, stop) - a) / rate          for k >= a

``a`` is the anchor tick (where ``v`` was latched), ``stop`` the watchdog tick at which the
robot halts. This is tick-by-tick Euler integration of a piecewise constant velocity, written
so that it does not depend on how the caller splits time into calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NEVER = np.iinfo(np.int64).max // 4
"""A tick that never comes (a robot that is stopped, or has no watchdog pending)."""

_TICK_TOLERANCE = 1e-9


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


def tick_at_or_before(t: float, rate_hz: float) -> int:
    """The last physics tick ``k`` with ``k / rate <= t`` (a tolerance of 1e-9 tick absorbs rounding)."""
    return math.floor(t * rate_hz + _TICK_TOLERANCE)


def latch_tick(t_applied: float, rate_hz: float) -> int:
    """The first physics tick strictly after ``t_applied`` [s]: where a command applied then takes effect."""
    return tick_at_or_before(t_applied, rate_hz) + 1


def watchdog_tick(t_applied: float, timeout_s: float, rate_hz: float) -> int:
    """The first tick at which a command applied at ``t_applied`` [s] is older than ``timeout_s``.

    A command is stale at tick ``k`` when ``k / rate - t_applied > timeout_s``; the robot stops there.
    """
    return tick_at_or_before(t_applied + timeout_s, rate_hz) + 1


@dataclass(frozen=True, eq=False)
class Motion:
    """The piecewise-linear motion of n robots since their last latch.

    ``anchor_tick`` (n,) int: tick at which the current velocity was latched; ``anchor`` (n, 2)
    [m; world frame]: position at that tick; ``velocity`` (n, 2) [m/s; world frame]: the
    latched velocity; ``stop_tick`` (n,) int: watchdog tick from which the robot stands still
    (:data:`NEVER` if none).
    """

    anchor_tick: np.ndarray
    anchor: np.ndarray
    velocity: np.ndarray
    stop_tick: np.ndarray

    @staticmethod
    def at_rest(positions) -> "Motion":
        """Robots standing still at ``positions`` (n, 2) [m; world frame] at tick 0."""
        p = np.array(positions, dtype=float).reshape(-1, 2)
        n = len(p)
        return Motion(np.zeros(n, dtype=np.int64), p, np.zeros((n, 2)), np.full(n, NEVER, dtype=np.int64))


def positions_at_ticks(motion: Motion, ticks, rate_hz: float) -> np.ndarray:
    """Positions (k, n, 2) [m; world frame] at physics ticks ``ticks`` (k,), each at or after the anchors."""
    k = np.asarray(ticks, dtype=np.int64).reshape(-1, 1)
    moved = (np.minimum(k, motion.stop_tick[None, :]) - motion.anchor_tick[None, :]) / rate_hz
    return motion.anchor[None, :, :] + motion.velocity[None, :, :] * moved[:, :, None]


def velocities_at_ticks(motion: Motion, ticks) -> np.ndarray:
    """Velocities (k, n, 2) [m/s; world frame] held from each tick in ``ticks`` (k,) to the next."""
    k = np.asarray(ticks, dtype=np.int64).reshape(-1, 1)
    moving = (k < motion.stop_tick[None, :])
    return motion.velocity[None, :, :] * moving[:, :, None]


def positions_at_time(motion: Motion, t: float, rate_hz: float) -> np.ndarray:
    """Positions (n, 2) [m; world frame] at time ``t`` [s], at or after every anchor tick."""
    stop_t = np.where(motion.stop_tick >= NEVER, np.inf, motion.stop_tick / rate_hz)
    moved = np.minimum(t, stop_t) - motion.anchor_tick / rate_hz
    return motion.anchor + motion.velocity * moved[:, None]


def velocities_at_time(motion: Motion, t: float, rate_hz: float) -> np.ndarray:
    """Velocities (n, 2) [m/s; world frame] in force at time ``t`` [s]."""
    return velocities_at_ticks(motion, [tick_at_or_before(t, rate_hz)])[0]


def relatch(motion: Motion, robots, tick: int, velocity, stop_tick, rate_hz: float) -> Motion:
    """Latch new world-frame ``velocity`` (r, 2) [m/s] for ``robots`` (r,) indices at ``tick``.

    Their new anchor is where the old motion put them at ``tick``; ``stop_tick`` (r,) gives each
    one's watchdog tick. Returns a new :class:`Motion`; the input is not changed.
    """
    idx = np.asarray(robots, dtype=np.int64).reshape(-1)
    anchor_tick = motion.anchor_tick.copy()
    anchor = motion.anchor.copy()
    vel = motion.velocity.copy()
    stop = motion.stop_tick.copy()
    since = anchor_tick[idx]
    if tick < since.max():
        raise ValueError(f"tick {tick} is before an anchor tick {since.max()}; latches go forward in time")
    # Where the old motion puts them at ``tick`` (the formula of positions_at_ticks, for idx only).
    anchor[idx] = anchor[idx] + vel[idx] * ((np.minimum(tick, stop[idx]) - since) / rate_hz)[:, None]
    anchor_tick[idx] = tick
    vel[idx] = np.asarray(velocity, dtype=float).reshape(-1, 2)
    stop[idx] = np.asarray(stop_tick, dtype=np.int64).reshape(-1)
    return Motion(anchor_tick, anchor, vel, stop)


def euler_step(positions, velocities, dt: float) -> np.ndarray:
    """One explicit tick: ``p + v dt`` for positions (n, 2) [m] and velocities (n, 2) [m/s]."""
    return np.asarray(positions, dtype=float) + np.asarray(velocities, dtype=float) * dt
