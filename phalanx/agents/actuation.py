"""Driving a base that cannot track slow speeds: friction compensation below the control law.

The paper's robots cannot track speeds below about 1.5 cm/s (floor friction). A plain
velocity command under that threshold does nothing, so a robot stalls wherever its total
command is small but not zero: with ``kappa = 1`` the formation freezes with up to 15 mm of
edge error, and every bias estimate absorbs that error instead of the true discrepancy.

:class:`FrictionCompensator` is the robot's motor-side fix, below the (unchanged) control law.
A command at or above the breakaway speed passes through. A slower one is integrated, with a
leak of time constant ``leak_s``, into the displacement the law has asked for and the base has
not made; once that is worth one tick at the breakaway speed (the smallest motion the base can
make) it is paid in one tick. A steady slow command (a systematic error the law is correcting) builds up
and is executed; zero-mean sensor noise leaks away before it reaches the threshold, so a robot
whose law asks for nothing on average stays still, as the friction would keep it.
Everything here is in the robot's own body frame and on its own clock.
"""

from __future__ import annotations

import math

import numpy as np


class FrictionCompensator:
    """Leaky integrate-and-pay at the breakaway speed ``breakaway_m_s`` [m/s] (0 disables it).

    ``period_s`` nominal tick period [s]; ``leak_s`` leak time constant [s]. A payment is due
    when the owed displacement reaches ``breakaway_m_s * period_s`` [m]; a steady command
    slower than ``breakaway_m_s * period_s / leak_s`` [m/s] is never executed.
    """

    def __init__(self, breakaway_m_s: float, period_s: float, leak_s: float = 5.0):
        if not (math.isfinite(breakaway_m_s) and breakaway_m_s >= 0):
            raise ValueError(f"breakaway speed {breakaway_m_s!r} must be zero or more m/s")
        if not (period_s > 0 and leak_s > 0):
            raise ValueError("period_s and leak_s must be positive seconds")
        self.breakaway_m_s = float(breakaway_m_s)
        self.period_s = float(period_s)
        self.leak_s = float(leak_s)
        self._owed = np.zeros(2)

    @property
    def owed(self) -> np.ndarray:
        """Displacement asked for and not yet scheduled (2,) [m; body frame]."""
        return self._owed.copy()

    def command(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """The velocity to send (2,) [m/s; body frame] for the law's ``velocity`` over ``dt`` [s]."""
        u = np.asarray(velocity, dtype=float)
        if self.breakaway_m_s == 0.0:
            return u
        if math.hypot(u[0], u[1]) >= self.breakaway_m_s:
            self._owed[:] = 0.0
            return u
        self._owed = self._owed * math.exp(-max(dt, 0.0) / self.leak_s) + u * max(dt, 0.0)
        if math.hypot(self._owed[0], self._owed[1]) < self.breakaway_m_s * self.period_s:
            return np.zeros(2)
        pulse = self._owed / self.period_s
        self._owed = np.zeros(2)
        return pulse
