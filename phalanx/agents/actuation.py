"""Driving a base that cannot track slow speeds: friction compensation below the control law.

The paper's robots cannot track speeds below about 1.5 cm/s (floor friction). A plain
velocity command under that threshold does nothing, so a robot stalls wherever its total
command is small but not zero: with ``kappa = 1`` the formation freezes with up to 15 mm of
edge error, and every bias estimate absorbs that error instead of the true discrepancy.

:class:`FrictionCompensator` is the robot's motor-side fix, below the (unchanged) control law:
first-order sigma-delta (error-feedback) pulse modulation around the breakaway speed ``b``.
It keeps the displacement the law has commanded and the base has not made, ``e`` [m; body
frame]. Each tick it wants ``v = u + e / T`` (the law's command plus what is owed, paid over
the nominal period ``T``) and sends

- ``v`` itself when ``|v| >= b`` (the base tracks it; nothing is owed afterwards),
- a pulse at the breakaway speed along ``v`` when ``b / 2 <= |v| < b``,
- nothing when ``|v| < b / 2``,

and books the difference between what the law asked for and what it sent over the interval
that actually followed. The owed displacement therefore stays within ``b T / 2`` (plus what
clock jitter adds): the base executes exactly what the law commands, up to that bounded
residual, at every speed. There is no leak and no dead band, so nothing is lost: a steady
command of 0.5 mm/s is executed in full on average, and the map is odd (``-u`` gives the
mirror pulses), so zero-mean noise gives zero-mean motion. With ``b = 0`` (a base without
friction, the default when the platform declares none) it is the identity.

Everything here is in the robot's own body frame and on its own clock; ``b`` is the robot's
own platform parameter (its configured breakaway speed), never the world's truth.
"""

from __future__ import annotations

import math

import numpy as np

# pulses are sent a hair above the breakaway speed so that the float32 rounding of a command
# on the wire never puts one just below it
_PULSE_MARGIN = 1.0 + 1e-4


class FrictionCompensator:
    """Sigma-delta pulse modulation at the breakaway speed ``breakaway_m_s`` [m/s] (0 disables it).

    ``period_s`` the nominal tick period [s] over which an owed displacement is paid.
    :meth:`command` takes the law's velocity and the time since the previous call.
    """

    def __init__(self, breakaway_m_s: float, period_s: float):
        if not (math.isfinite(breakaway_m_s) and breakaway_m_s >= 0):
            raise ValueError(f"breakaway speed {breakaway_m_s!r} must be zero or more m/s")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s {period_s!r} must be a positive number of seconds")
        self.breakaway_m_s = float(breakaway_m_s)
        self.period_s = float(period_s)
        self._owed = np.zeros(2)
        self._asked = np.zeros(2)
        self._sent = np.zeros(2)

    @property
    def owed(self) -> np.ndarray:
        """Displacement commanded and not yet executed, as of the last call (2,) [m; body frame]."""
        return self._owed.copy()

    def command(self, velocity: np.ndarray, dt: float) -> np.ndarray:
        """The velocity to send (2,) [m/s; body frame] for the law's ``velocity``; ``dt`` [s] is
        the time since the previous call (over which the previous command was held)."""
        u = np.asarray(velocity, dtype=float)
        b = self.breakaway_m_s
        if b == 0.0:
            return u
        self._owed += (self._asked - self._sent) * max(float(dt), 0.0)
        v = u + self._owed / self.period_s
        speed = math.hypot(v[0], v[1])
        if speed >= b:
            y = v
        elif speed >= 0.5 * b:
            y = v * (b * _PULSE_MARGIN / speed)
        else:
            y = np.zeros(2)
        self._asked = u.copy()
        self._sent = y.copy()
        return y.copy()
