"""The page's joystick, turned into the same operator commands as ``phalanx operator`` (no I/O).

The page sends the stick's deflection ``x, y`` in [-1, 1] (shape frame: x right, y up) and
the rotation control's ``w`` in [-1, 1] (counter-clockwise positive) about 10 times a second
while it is held, and zeros when it is released. :class:`Drive` scales them to the fleet's
:class:`~phalanx.core.limits.Limits` (:meth:`~phalanx.core.limits.Limits.stick`: full deflection
is ``max_speed_m_s`` and ``max_rotation_deg_s`` exactly), quantises them so that a steady hand
does not publish a new command every message (and cuts the quantised motion back to the limits,
so rounding never goes beyond them), and sends a changed motion through an
:class:`phalanx.operator.keeper.OperatorLink` (per-robot sigmas from
:class:`phalanx.operator.commands.OperatorModel`, a fresh ``seq``, on ``op/K``; the keeper
holds and republishes it).

The scale buttons ramp the scale by ``scale_step`` over ``scale_over_s``, or longer where
``max_scale_rate`` needs it, and never out of ``[min_scale, max_scale]``.

Dead-man: :meth:`Drive.tick` stops a moving formation when no stick message came for
``deadman_s`` [s] (the page was closed, the tab hidden, the network lost); a page that goes
away also calls :meth:`Drive.release`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

from phalanx.core.limits import Limits
from phalanx.errors import InputError
from phalanx.operator.commands import ShapeMotion, clamped

DEFLECTION_STEP = 1 / 32
"""The stick's deflection is quantised to this (a power of two: full deflection stays exactly 1)."""


def _clamp(v: float, lim: float = 1.0) -> float:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise InputError(f"joystick value {v!r} must be a finite number in [-1, 1]")
    return max(-lim, min(lim, float(v)))


def _quantise(v: float, step: float) -> float:
    return round(v / step) * step


class Link(Protocol):
    """What the joystick drives: :class:`phalanx.operator.keeper.OperatorLink` (or a test's stand-in)."""

    def send(self, motion: ShapeMotion) -> int: ...

    def current(self) -> ShapeMotion | None: ...


class Drive:
    """Joystick state over ``link`` (anything with ``send(motion) -> seq`` and ``current()``)."""

    def __init__(
        self,
        link: Link,
        limits: Limits,
        *,
        scale_step: float = 1.1,
        scale_over_s: float = 2.0,
        deadman_s: float = 0.6,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.link = link
        self.limits = limits
        self.scale_step = scale_step
        self.scale_over_s = scale_over_s
        self.deadman_s = deadman_s
        self.clock = clock
        self._lock = threading.Lock()
        self._last_input = -math.inf
        self.motion: ShapeMotion | None = None
        self.sent_seq: int | None = None
        self.sent_label = ""
        self.sends = 0

    def _base(self) -> ShapeMotion:
        """The motion in force: this page's last one, with the scale the keeper has reached."""
        heard = self.link.current() or ShapeMotion()
        if self.motion is None:
            return heard
        return ShapeMotion(
            vx=self.motion.vx,
            vy=self.motion.vy,
            omega=self.motion.omega,
            scale=heard.scale,
            scale_target=heard.scale_target,
            scale_rate=heard.scale_rate,
            label=self.motion.label,
        )

    def _send(self, motion: ShapeMotion) -> None:
        self.sent_seq = self.link.send(motion)
        self.sent_label = motion.label
        self.motion = motion
        self.sends += 1

    def stick(self, x: float, y: float, w: float = 0.0) -> dict[str, Any]:
        """Apply the stick ``(x, y)`` (clamped to the unit disc) and rotation ``w`` (clamped to [-1, 1]);
        sends if the quantised motion changed."""
        x, y, w = _clamp(x, math.inf), _clamp(y, math.inf), _clamp(w)
        norm = math.hypot(x, y)
        if norm > 1.0:
            x, y = x / norm, y / norm
        q = DEFLECTION_STEP
        vx, vy, omega = self.limits.stick(_quantise(x, q), _quantise(y, q), _quantise(w, q))
        with self._lock:
            self._last_input = self.clock()
            base = self._base()
            if vx == vy == omega == 0.0:
                new = base.stopped()
            else:
                label = f"drive {vx:g} {vy:g} m/s {math.degrees(omega):g} deg/s"
                new = clamped(replace(base, vx=vx, vy=vy, omega=omega, label=label), self.limits)
            if (base.vx, base.vy, base.omega) != (new.vx, new.vy, new.omega):
                self._send(new)
            return self.status()

    def release(self) -> dict[str, Any]:
        """The stick was let go: stop translating and rotating."""
        return self.stick(0.0, 0.0, 0.0)

    def scale(self, direction: object) -> dict[str, Any]:
        """Scale the formation up (``+1``) or down (``-1``) by ``scale_step`` over ``scale_over_s``
        (longer if ``max_scale_rate`` needs it)."""
        if direction not in (1, -1):
            raise InputError(f"scale direction {direction!r}: use 1 (bigger) or -1 (smaller)")
        with self._lock:
            base = self._base()
            target = base.scale_target * (self.scale_step if direction > 0 else 1.0 / self.scale_step)
            target = self.limits.clip_scale(round(target, 6))
            self._send(clamped(base.scaling(base.scale, target, self.scale_over_s), self.limits))
            return self.status()

    def tick(self) -> bool:
        """Dead-man check; call a few times a second. True if it stopped the formation."""
        with self._lock:
            m = self.motion
            moving = m is not None and (m.vx, m.vy, m.omega) != (0.0, 0.0, 0.0)
            if m is not None and moving and self.clock() - self._last_input > self.deadman_s:
                self._send(m.stopped())
                return True
            return False

    def status(self) -> dict[str, Any]:
        """What the page shows: the last command this page sent (seq, label)."""
        return {
            "sent_seq": self.sent_seq,
            "sent_label": self.sent_label,
            "max_speed": self.limits.max_speed_m_s,
            "max_omega_deg": self.limits.max_rotation_deg_s,
        }
