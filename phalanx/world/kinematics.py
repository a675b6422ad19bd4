"""Kinematics of omnidirectional robots on a fixed physics grid: pure functions, state in/out.

Each robot ``i`` is a point ``p_i`` [m; world frame] with a fixed heading ``h_i`` [rad; world
frame]. It is commanded in its own body frame, ``u_i`` [m/s; body frame], and moves with
``p_i' = R(h_i) u_i`` [m/s; world frame], after the wheels' dead-zone and speed limit
(:func:`actuate`).

Time is a grid of physics ticks ``k = 0, 1, 2, ...`` at ``t_k = k / rate`` [s; world clock].
A velocity is *latched* at a tick and held (zero-order hold) until the next latch or until the
watchdog tick that stops the robot; both are ticks, so motion is piecewise linear in time with
corners on ticks only. Between corners the velocity is constant, so positions follow in closed
form from the last latch (:class:`Motion`)::

    p(t) = anchor + v * (min(t, stop) - start)          for t >= start

which is tick-by-tick Euler integration of that piecewise constant velocity, written so that it
does not depend on how a caller splits time into calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

_TICK_TOLERANCE = 1e-9


def tick_at_or_before(t: float, rate_hz: float) -> int:
    """The last physics tick ``k`` with ``k / rate <= t`` (a tolerance of 1e-9 tick absorbs rounding)."""
    return math.floor(t * rate_hz + _TICK_TOLERANCE)


def watchdog_tick(t_applied: float, timeout_s: float, rate_hz: float) -> int:
    """The first tick at which a command applied at ``t_applied`` [s] is older than ``timeout_s``.

    A command is stale at tick ``k`` when ``k / rate - t_applied > timeout_s``; the robot stops there.
    """
    return tick_at_or_before(t_applied + timeout_s, rate_hz) + 1


def command_velocity(vx: float, vy: float, heading: float, max_speed: float, deadzone: float) -> tuple[float, float]:
    """One robot's world-frame velocity [m/s] for the body-frame command ``(vx, vy)`` [m/s].

    The scalar form of rotating the saturated, dead-zoned command into the world frame for the command path (one robot at a
    time): dead-zone, then saturation, then rotation by ``heading`` [rad].
    """
    speed = math.hypot(vx, vy)
    if speed < deadzone or speed == 0.0:
        return 0.0, 0.0
    if speed > max_speed:
        vx, vy = vx * (max_speed / speed), vy * (max_speed / speed)
    c, s = math.cos(heading), math.sin(heading)
    return c * vx - s * vy, s * vx + c * vy


@dataclass(frozen=True, eq=False)
class Motion:
    """The piecewise-linear motion of n robots since each one's last latch.

    Robot ``i`` is at ``anchor[i]`` [m; world frame] at time ``start[i]`` [s] (the tick at
    which its velocity was latched) and moves at ``velocity[i]`` [m/s; world frame] until
    ``stop[i]`` [s] (its watchdog tick; ``inf`` if none), then stands still.
    """

    start: np.ndarray
    anchor: np.ndarray
    velocity: np.ndarray
    stop: np.ndarray

    @staticmethod
    def at_rest(positions: ArrayLike) -> Motion:
        """Robots standing still at ``positions`` (n, 2) [m; world frame] from time 0."""
        p = np.array(positions, dtype=float).reshape(-1, 2)
        n = len(p)
        return Motion(np.zeros(n), p, np.zeros((n, 2)), np.full(n, np.inf))


def track(
    anchor_x: np.ndarray,
    anchor_y: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    start: np.ndarray,
    stop: np.ndarray,
    t: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line motion held until ``stop``: ``x = anchor_x + vx * (min(t, stop) - start)``.

    Arguments broadcast: anchors [m], velocities [m/s], ``start``, ``stop`` and ``t`` [s], with
    ``t >= start``. Returns the positions x, y [m].
    """
    moved = np.minimum(t, stop) - start
    return anchor_x + vx * moved, anchor_y + vy * moved


def positions_at(motion: Motion, t: ArrayLike) -> np.ndarray:
    """Positions [m; world frame] at time ``t`` [s]: (n, 2) for a scalar, (k, n, 2) for times (k,)."""
    if np.ndim(t) == 0:
        moved = np.minimum(float(np.asarray(t)), motion.stop) - motion.start
        return np.asarray(motion.anchor + motion.velocity * moved[:, None], dtype=float)
    tt = np.asarray(t, dtype=float)
    tk = tt.reshape(-1, 1)
    x, y = track(
        motion.anchor[:, 0],
        motion.anchor[:, 1],
        motion.velocity[:, 0],
        motion.velocity[:, 1],
        motion.start,
        motion.stop,
        tk,
    )
    return np.stack([x, y], axis=-1)


def velocities_at(motion: Motion, t: ArrayLike) -> np.ndarray:
    """Velocities [m/s; world frame] in force at time ``t`` [s]: (n, 2), or (k, n, 2) for times (k,)."""
    if np.ndim(t) == 0:
        return np.asarray(motion.velocity * (float(np.asarray(t)) < motion.stop)[:, None], dtype=float)
    moving = np.asarray(t, dtype=float).reshape(-1, 1) < motion.stop[None, :]
    return motion.velocity[None, :, :] * moving[:, :, None]


def relatch(
    motion: Motion,
    robots: Sequence[int],
    t_latch: float,
    velocity: Sequence[tuple[float, float]],
    stop: Sequence[float],
) -> Motion:
    """Latch new world-frame ``velocity`` (r, 2) [m/s] for ``robots`` (r,) indices at time ``t_latch`` [s].

    Each one's new anchor is where the old motion put it at ``t_latch``; ``stop`` (r,) [s] gives
    each one's watchdog time (``inf`` for none). Returns a new :class:`Motion`; the input is
    not changed.
    """
    start = motion.start.copy()
    anchor = motion.anchor.copy()
    vel = motion.velocity.copy()
    halt = motion.stop.copy()
    for i, (vx, vy), s in zip(robots, velocity, stop):
        if t_latch < start[i]:
            raise ValueError(
                f"robot index {i}: latch time {t_latch} is before its last latch {start[i]}; latches go forward in time"
            )
        moved = min(t_latch, halt[i]) - start[i]
        anchor[i, 0] = anchor[i, 0] + vel[i, 0] * moved
        anchor[i, 1] = anchor[i, 1] + vel[i, 1] * moved
        start[i] = t_latch
        vel[i, 0], vel[i, 1] = vx, vy
        halt[i] = s
    return Motion(start, anchor, vel, halt)


# ------------------------------------------------------------------ the wheel-speed PI base


@dataclass(frozen=True)
class WheelLoop:
    """Parameters of a base whose wheel-speed loop integrates its error (``world.base = "pi"``).

    A proportional-integral speed loop sees the wheels' speed (encoders) and drives the motor;
    the drive ``d`` [m/s] is the speed the motor runs at once it turns, reached with a
    first-order lag. Friction on the floor decides whether it turns (stiction)::

        e  = u - v                  u the command (saturated at max_speed), v the base's velocity
        z' = ki * e                 the integrator [m/s], kept across commands, each axis within max_speed + static
        d  = kp * e + z
        tau * v' = d - v            while |d| > f(|v|), else v = 0 (the floor holds the robot)

    The friction threshold ``f`` is a speed: ``f(0) = static`` (the breakaway, from rest) and
    ``f(s) = kinetic + (static - kinetic) * exp(-(s / stribeck)^2)`` while moving (a Stribeck
    curve; ``stribeck = 0``: ``kinetic`` at any speed). A command under the breakaway still
    moves the robot: the integrator winds the drive up to the breakaway, the robot slips off,
    runs past the command, the drive falls under the kinetic threshold and it sticks again
    (stick-slip), at a mean speed that the integrator holds to the command. ``kp`` [-],
    ``ki`` [1/s], ``tau`` [s], speeds [m/s], ``dt`` [s] the integration step (one physics tick).
    """

    kp: float
    ki: float
    tau: float
    static: float
    kinetic: float
    stribeck: float
    max_speed: float
    dt: float


@dataclass(frozen=True, eq=False)
class WheelLoopState:
    """The PI bases of n robots: ``velocity`` (n, 2) [m/s; body frame] held over the last tick,
    ``integral`` (n, 2) [m/s] the speed loop's integrator (each axis within ``max_speed + static``), ``enabled`` (n,) 1.0 while the loop
    drives the motor and 0.0 after the motor watchdog (drive off, integrator held at zero)."""

    velocity: np.ndarray
    integral: np.ndarray
    enabled: np.ndarray

    @staticmethod
    def at_rest(n: int) -> WheelLoopState:
        """n bases standing still, integrators at zero, motors enabled."""
        return WheelLoopState(np.zeros((n, 2)), np.zeros((n, 2)), np.ones(n))


def friction_speed(speed: np.ndarray, loop: WheelLoop) -> np.ndarray:
    """The drive [m/s] the floor holds at ``speed`` (n,) [m/s]: the breakaway at rest, the Stribeck
    curve (or the kinetic level) while moving."""
    if loop.stribeck > 0.0:
        moving = loop.kinetic + (loop.static - loop.kinetic) * np.exp(-((speed / loop.stribeck) ** 2))
    else:
        moving = np.full_like(speed, loop.kinetic)
    return np.where(speed > 0.0, moving, loop.static)


def saturate(command: np.ndarray, max_speed: float) -> np.ndarray:
    """Commands (n, 2) [m/s] cut down to ``max_speed`` [m/s] in norm, their direction kept."""
    speed = np.hypot(command[:, 0], command[:, 1])
    over = speed > max_speed
    if not over.any():
        return command
    out = command.copy()
    out[over] *= (max_speed / speed[over])[:, None]
    return out


def wheel_loop_step(state: WheelLoopState, command: np.ndarray, loop: WheelLoop) -> WheelLoopState:
    """One physics tick of n PI bases: the velocity (n, 2) [m/s; body frame] they hold over the tick.

    ``command`` (n, 2) [m/s; body frame], already saturated (:func:`saturate`); zero for a robot
    whose watchdog fired. Explicit Euler on the loop and the motor lag, the friction threshold
    taken at the speed of the tick before. The input is not changed.
    """
    v, en = state.velocity, state.enabled[:, None]
    err = command - v
    limit = loop.max_speed + loop.static
    z = np.clip((state.integral + (loop.ki * loop.dt) * err) * en, -limit, limit)
    drive = (loop.kp * err + z) * en
    a = loop.dt / loop.tau
    speed = np.hypot(v[:, 0], v[:, 1])
    runs = np.hypot(drive[:, 0], drive[:, 1]) > friction_speed(speed, loop)
    velocity = (v + a * (drive - v)) * runs[:, None]
    return WheelLoopState(velocity, z, state.enabled)


def wheel_loop_run(
    state: WheelLoopState, command: np.ndarray, loop: WheelLoop, first_tick: int, ticks: int, watchdog: np.ndarray
) -> tuple[WheelLoopState, np.ndarray]:
    """``ticks`` physics ticks of n PI bases from tick ``first_tick`` on, the command held.

    ``command`` (n, 2) [m/s; body frame], saturated; ``watchdog`` (n,) the tick at which each
    robot's motor watchdog fires (from then on its command is zero, its drive off and its
    integrator reset to zero). Returns the state after the last tick and the velocities (ticks,
    n, 2) [m/s; body frame] held over each tick. The inputs are not changed.
    """
    n = len(command)
    out = np.empty((ticks, n, 2))
    u = command * state.enabled[:, None]
    fire = watchdog[state.enabled > 0.0]
    next_fire = int(fire.min()) if len(fire) else None
    for j in range(ticks):
        k = first_tick + j
        if next_fire is not None and k >= next_fire:
            stale = watchdog <= k
            u = np.where(stale[:, None], 0.0, u)
            enabled = np.where(stale, 0.0, state.enabled)
            state = WheelLoopState(state.velocity, state.integral * enabled[:, None], enabled)
            later = watchdog[enabled > 0.0]
            next_fire = int(later.min()) if len(later) else None
        state = wheel_loop_step(state, u, loop)
        out[j] = state.velocity
    return state, out
