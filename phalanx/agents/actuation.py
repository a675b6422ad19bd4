"""Driving a base that cannot track slow speeds: friction compensation below the control law.

The paper's robots cannot track speeds below about 1.5 cm/s (floor friction). A plain
velocity command under that threshold does nothing, so a robot stalls wherever its total
command is small but not zero: with ``kappa = 1`` the formation freezes with up to 15 mm of
edge error, and every bias estimate absorbs that error instead of the true discrepancy.

:class:`FrictionCompensator` is the robot's motor-side fix, below the (unchanged) control law:
pulse-width modulation at the breakaway speed ``b`` with first-order sigma-delta (error
feedback) on what is left. It keeps the displacement the law has commanded and the base has
not made, ``e`` [m; body frame]. Each tick it wants ``v = u + e / T`` (the law's command plus
what is owed, paid over the nominal period ``T``) and sends

- ``v`` itself, held until the next tick, when ``|v| >= b`` (the base tracks it),
- otherwise a pulse at the breakaway speed along ``v`` lasting ``tau = |v| T / b``, the time
  that makes the displacement owed over the tick, followed by a stop (:class:`Drive`: the
  robot's loop sends the stop when the pulse ends, on the robot's own clock), starting after a
  delay drawn uniformly in ``[0, T - tau]`` from the robot's own seeded generator (a stop at the
  tick, the pulse at its start: it still ends before the nominal next tick),
- with pulses never shorter than ``min_pulse_s``: a shorter one is sent at that length when
  ``tau >= min_pulse_s / 2`` and not at all otherwise (the sigma-delta step).

The dither is what keeps a pulse from landing at the same phase of the neighbours' range
samples tick after tick: a robot whose clock runs in step with the world's (skew within 0.01 %)
otherwise samples its neighbours mid-pulse always the same way, which acts on the law as a range
bias (6 % of drift speed on the paper's square). Whole-tick drives (``|v| >= b``, or
``min_pulse_s >= T``) start at the tick.

It books the difference between what the law asked for and what it sent over the interval
that actually followed (a tick that comes before the pulse ends cuts it short, one that comes
before it starts pre-empts it, and the booking knows). The owed displacement therefore stays within ``b min_pulse_s / 2`` (plus what
clock jitter adds): the base executes what the law commands, up to that bounded residual, at
every speed. A base that latches commands on a grid of physics ticks lengthens or shortens
each pulse by up to one of its ticks; the agent does not know that grid, and its ticks fall at
every phase of it, so that rounding is zero-mean noise of at most ``b`` times one physics tick
per pulse (0.15 mm at 1.5 cm/s and 100 Hz), not a bias. There is no leak and no dead band, so
nothing is lost, and the map is odd (``-u`` gives the mirror pulses), so zero-mean noise gives
zero-mean motion. With ``min_pulse_s >= T`` every pulse lasts a whole tick (the modulator
Phalanx shipped before, 3 mm per pulse at 1.5 cm/s and 5 Hz). With ``b = 0`` (a base without
friction, the default when the platform declares none) it is the identity.

Everything here is in the robot's own body frame and on its own clock; ``b`` is the robot's
own platform parameter (its configured breakaway speed), never the world's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# pulses are sent a hair above the breakaway speed so that the float32 rounding of a command
# on the wire never puts one just below it
_PULSE_MARGIN = 1.0 + 1e-4


@dataclass(frozen=True, eq=False)
class Drive:
    """What to send the base: ``velocity`` (2,) [m/s; body frame] from ``delay_s`` [s; own clock]
    after the tick (a stop before that) for ``duration_s`` [s] and then a stop, or until the next
    command when ``duration_s`` is ``inf``."""

    velocity: np.ndarray
    duration_s: float = math.inf
    delay_s: float = 0.0

    def displacement(self, dt: float) -> np.ndarray:
        """The displacement (2,) [m; body frame] it commands over the ``dt`` [s] that follow."""
        dt = max(float(dt), 0.0)
        return self.velocity * max(min(dt, self.delay_s + self.duration_s) - self.delay_s, 0.0)

    def mean_velocity(self, dt: float) -> np.ndarray:
        """The mean velocity (2,) [m/s; body frame] it commands over the ``dt`` [s] that follow
        (``velocity`` itself for a held command or ``dt <= 0``)."""
        if (self.delay_s == 0.0 and math.isinf(self.duration_s)) or dt <= 0.0:
            return self.velocity.copy()
        return self.displacement(dt) / float(dt)


class FrictionCompensator:
    """Pulse-width and sigma-delta modulation at the breakaway speed ``breakaway_m_s`` [m/s]
    (0 disables it).

    ``period_s`` the nominal tick period [s] over which an owed displacement is paid;
    ``min_pulse_s`` [s] the shortest pulse sent (``>= period_s``: whole-tick pulses only);
    ``rng`` (a seeded ``np.random.Generator``) dithers where a pulse starts within the tick
    (uniform delay in ``[0, period_s - tau]``), ``None`` starts every pulse at the tick.
    :meth:`command` takes the law's velocity and the time since the previous call.
    """

    def __init__(
        self,
        breakaway_m_s: float,
        period_s: float,
        min_pulse_s: float = 0.0,
        rng: np.random.Generator | None = None,
    ):
        if not (math.isfinite(breakaway_m_s) and breakaway_m_s >= 0):
            raise ValueError(f"breakaway speed {breakaway_m_s!r} must be zero or more m/s")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s {period_s!r} must be a positive number of seconds")
        if not (math.isfinite(min_pulse_s) and min_pulse_s >= 0):
            raise ValueError(f"min_pulse_s {min_pulse_s!r} must be zero or more seconds")
        self.breakaway_m_s = float(breakaway_m_s)
        self.period_s = float(period_s)
        self.min_pulse_s = float(min_pulse_s)
        self._rng = rng
        self._owed = np.zeros(2)
        self._asked = np.zeros(2)
        self._sent = Drive(np.zeros(2))

    @property
    def owed(self) -> np.ndarray:
        """Displacement commanded and not yet executed, as of the last call (2,) [m; body frame]."""
        return self._owed.copy()

    def command(self, velocity: np.ndarray, dt: float) -> Drive:
        """What to send for the law's ``velocity`` (2,) [m/s; body frame]; ``dt`` [s] is the time
        since the previous call (over which the previous drive was in force)."""
        u = np.asarray(velocity, dtype=float)
        b = self.breakaway_m_s
        if b == 0.0:
            return Drive(u.copy())
        dt = max(float(dt), 0.0)
        self._owed += self._asked * dt - self._sent.displacement(dt)
        T = self.period_s
        v = u + self._owed / T
        speed = math.hypot(v[0], v[1])
        if speed >= b:
            drive = Drive(v)
        else:
            pulse = b * _PULSE_MARGIN
            tau = speed * T / pulse
            m = self.min_pulse_s
            if tau < 0.5 * m or speed == 0.0:
                drive = Drive(np.zeros(2))
            else:
                tau = max(tau, m)
                if tau >= T:
                    drive = Drive(v * (pulse / speed))
                else:
                    delay = 0.0 if self._rng is None else float(self._rng.uniform(0.0, T - tau))
                    drive = Drive(v * (pulse / speed), tau, delay)
        self._asked = u.copy()
        self._sent = drive
        return Drive(drive.velocity.copy(), drive.duration_s, drive.delay_s)
