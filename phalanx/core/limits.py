"""How fast the operator may move the shape, as one object: check, clamp, explain (no I/O).

:class:`Limits` holds the scenario's ``[limits]`` (``phalanx.scenario.LimitsSpec`` declares the
fields, their ranges and defaults; :meth:`Limits.of` turns one into this object). Every path
that can move a robot goes through it:

- :meth:`Limits.excesses` lists what a shape motion goes beyond (the scenario's script steps,
  the operator's verbs); :meth:`Excess.explain` is the one line that names the limit and the fix;
- :meth:`Limits.clamp` cuts a motion down to the nearest one within them (``--clamp``, teleop,
  the cockpit, the keeper's command in force);
- :meth:`Limits.stick` maps a joystick's deflection onto them (full deflection is the limit
  exactly, never beyond);
- every robot's own clamp (:class:`phalanx.agents.controller.Controller`) keeps its scale in
  range and its rate within ``max_scale_rate``, and ramps its motion parameters at
  ``max_accel_m_s2`` at most.

A motion is anything with ``vx``, ``vy`` [m/s; shape frame], ``omega`` [rad/s], ``scale``,
``scale_target`` and ``scale_rate`` [1/s] (:class:`MotionLike`); :meth:`Limits.clamp` returns
the six numbers (:class:`MotionValues`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple, Protocol

from phalanx.errors import LimitError

_SLACK = 1e-9  # relative: a value equal to its limit after float rounding is within it


class MotionLike(Protocol):
    """A shape motion: centroid velocity, turn rate, and the scale ramp."""

    @property
    def vx(self) -> float: ...
    @property
    def vy(self) -> float: ...
    @property
    def omega(self) -> float: ...
    @property
    def scale(self) -> float: ...
    @property
    def scale_target(self) -> float: ...
    @property
    def scale_rate(self) -> float: ...


class MotionValues(NamedTuple):
    """A shape motion's six numbers, as :meth:`Limits.clamp` returns them."""

    vx: float
    vy: float
    omega: float
    scale: float
    scale_target: float
    scale_rate: float


@dataclass(frozen=True)
class Excess:
    """One limit a motion goes beyond: ``quantity`` is ``speed``, ``rotation``, ``scale`` or
    ``scale_rate``; ``limit`` the ``[limits]`` field; ``what`` the motion's value in words;
    ``fix`` what would bring it within (the caller adds its own way out: ``--clamp``, raising
    the limit)."""

    quantity: str
    limit: str
    what: str
    fix: str
    need_s: float | None = None  # for a scale ramp: the shortest duration the rate limit allows [s]

    def explain(self, way_out: str = "") -> str:
        """One line: what goes beyond which limit, and the fix (``way_out`` appended with "or")."""
        tail = f"{self.fix} or {way_out}" if way_out else self.fix
        return f"{self.what} is beyond {self.limit}; {tail}"


@dataclass(frozen=True)
class Limits:
    """The operator's limits: ``max_speed_m_s`` [m/s] of the centroid, ``max_rotation_deg_s``
    [deg/s] about it, ``max_scale_rate`` [1/s], the scale range ``[min_scale, max_scale]``, and
    ``max_accel_m_s2`` [m/s^2], how fast a robot lets its motion parameters change (the robots'
    own clamp: the operator's commands are steps, the robots ramp them), and
    ``shape_first_error_m`` [m]: a robot follows the operator's motion in full while every edge it
    measures is within this of its length, less and less beyond, not at all from twice it or
    with a neighbour lost (the shape comes first)."""

    max_speed_m_s: float = 0.15
    max_rotation_deg_s: float = 10.0
    max_scale_rate: float = 0.025
    min_scale: float = 0.75
    max_scale: float = 1.5
    max_accel_m_s2: float = 0.5
    shape_first_error_m: float = 0.05

    @classmethod
    def of(cls, spec: object) -> Limits:
        """The limits of ``spec``: anything with the five fields as attributes (the scenario's
        ``LimitsSpec``, or a :class:`Limits`)."""
        if isinstance(spec, Limits):
            return spec
        return cls(**{f.name: float(getattr(spec, f.name)) for f in fields(cls)})

    @property
    def max_omega_rad_s(self) -> float:
        return math.radians(self.max_rotation_deg_s)

    def describe(self) -> str:
        """The limits in one line, for status output and logs."""
        return (
            f"{self.max_speed_m_s:g} m/s, {self.max_rotation_deg_s:g} deg/s, "
            f"scale {self.min_scale:g}-{self.max_scale:g} at {self.max_scale_rate:g}/s at most"
        )

    # ------------------------------------------------------------------ check and explain

    def clip_scale(self, s: float) -> float:
        """``s`` moved into ``[min_scale, max_scale]``."""
        return min(max(float(s), self.min_scale), self.max_scale)

    def ramp_s(self, gap: float) -> float:
        """The shortest time [s] the scale rate limit allows for a scale change of ``gap``."""
        return abs(gap) / self.max_scale_rate

    def excesses(self, m: MotionLike, from_scale: float | None = None) -> list[Excess]:
        """What ``m`` goes beyond, in the order speed, rotation, scale range, scale rate.

        ``from_scale``: the scale in force before ``m``; a motion whose ``scale`` differs from it
        jumps at once, which the scale rate refuses. A ramp with rate 0 toward a target other
        than its scale is a jump too. The motion's values must be finite (the caller refuses
        non-finite ones first)."""
        out: list[Excess] = []
        speed = math.hypot(m.vx, m.vy)
        if speed > self.max_speed_m_s * (1 + _SLACK):
            out.append(
                Excess(
                    "speed",
                    f"limits.max_speed_m_s = {self.max_speed_m_s:g} m/s",
                    f"translation speed {speed:g} m/s",
                    "go slower",
                )
            )
        if abs(m.omega) > self.max_omega_rad_s * (1 + _SLACK):
            out.append(
                Excess(
                    "rotation",
                    f"limits.max_rotation_deg_s = {self.max_rotation_deg_s:g} deg/s",
                    f"rotation {math.degrees(m.omega):g} deg/s",
                    "turn slower",
                )
            )
        lo, hi = self.min_scale, self.max_scale
        if not lo <= m.scale_target <= hi:
            out.append(
                Excess(
                    "scale",
                    f"the limits' scale range [{lo:g}, {hi:g}]",
                    f"scale {m.scale_target:g}",
                    "pick a factor inside it",
                )
            )
        if from_scale is not None and math.isfinite(from_scale) and abs(m.scale - from_scale) > 1e-9:
            need = self.ramp_s(m.scale - from_scale)
            out.append(
                Excess(
                    "scale_rate",
                    f"limits.max_scale_rate = {self.max_scale_rate:g}/s",
                    f"scaling from {from_scale:g} to {m.scale:g} at once",
                    f"ramp over {need:.3g} s or more",
                    need,
                )
            )
            return out
        gap = m.scale_target - m.scale
        jump = m.scale_rate == 0.0 and abs(gap) > 1e-9
        if jump or abs(m.scale_rate) > self.max_scale_rate * (1 + _SLACK):
            need = self.ramp_s(gap)
            how = "at once" if jump else f"at {abs(m.scale_rate):g}/s"
            out.append(
                Excess(
                    "scale_rate",
                    f"limits.max_scale_rate = {self.max_scale_rate:g}/s",
                    f"scaling from {m.scale:g} to {m.scale_target:g} {how}",
                    f"ramp over {need:.3g} s or more",
                    need,
                )
            )
        return out

    def check(self, m: MotionLike, from_scale: float | None = None, way_out: str = "pass --clamp") -> None:
        """Raise :class:`~phalanx.errors.LimitError` explaining the first limit ``m`` goes beyond."""
        found = self.excesses(m, from_scale)
        if found:
            raise LimitError(found[0].explain(way_out))

    # ------------------------------------------------------------------ clamp

    def clamp(self, m: MotionLike, from_scale: float | None = None) -> MotionValues:
        """The motion nearest ``m`` within the limits: speed and turn rate cut down (the
        direction kept), the scale and its target moved into range, a scale that would jump
        from ``from_scale`` started there instead, and a ramp too fast for ``max_scale_rate``
        (or a jump: rate 0 toward another target) run at ``max_scale_rate``."""
        vx, vy, omega = float(m.vx), float(m.vy), float(m.omega)
        speed = math.hypot(vx, vy)
        if speed > self.max_speed_m_s * (1 + _SLACK):
            k = self.max_speed_m_s / speed
            vx, vy = vx * k, vy * k
        if abs(omega) > self.max_omega_rad_s * (1 + _SLACK):
            omega = math.copysign(self.max_omega_rad_s, omega)
        target = self.clip_scale(m.scale_target)
        rate = float(m.scale_rate)
        if from_scale is not None and math.isfinite(from_scale) and abs(m.scale - from_scale) > 1e-9:
            scale = self.clip_scale(from_scale)  # a jump of the scale in force: ramp from it instead
            rate = 0.0
        else:
            scale = self.clip_scale(m.scale)
        gap = target - scale
        if abs(gap) > 1e-9 and (rate == 0.0 or abs(rate) > self.max_scale_rate):
            rate = math.copysign(self.max_scale_rate, gap)
        elif abs(rate) > self.max_scale_rate:
            rate = math.copysign(self.max_scale_rate, rate)
        return MotionValues(vx, vy, omega, scale, target, rate)

    def ramp_from(self, s_now: float | None, scale: float, target: float, rate: float) -> tuple[float, float, float]:
        """The scale ramp ``(start, target, rate)`` [-, -, 1/s] a robot executes for a command
        asking for ``scale`` now, ramping to ``target`` at ``rate``, when its scale is ``s_now``
        (None: no command yet, the command's scale is taken as it is, in range). The ramp starts
        at ``s_now`` (the scale never jumps), the target is moved into range, the rate is at
        most ``max_scale_rate`` and is ``max_scale_rate`` for "at once" (rate 0 toward
        another target). What every robot's own clamp does, and what the keeper holds."""
        start = self.clip_scale(scale) if s_now is None else self.clip_scale(s_now)
        goal = self.clip_scale(target)
        speed = min(abs(float(rate)), self.max_scale_rate)
        if speed == 0.0 and abs(goal - start) > 1e-9:
            speed = self.max_scale_rate
        return start, goal, speed

    def stick(self, x: float, y: float, w: float) -> tuple[float, float, float]:
        """A joystick's ``(vx, vy, omega)`` [m/s, m/s, rad/s] for deflection ``(x, y)`` (cut to
        the unit disc) and turn ``w`` (cut to [-1, 1]): full deflection is the limit exactly."""
        norm = math.hypot(x, y)
        if norm > 1.0:
            x, y = x / norm, y / norm
        w = min(max(w, -1.0), 1.0)
        return x * self.max_speed_m_s, y * self.max_speed_m_s, w * self.max_omega_rad_s
