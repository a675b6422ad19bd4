"""Each agent's own clock: offset, skew and a jittery tick schedule.

Every agent keeps time on its own clock and nowhere else: all of its ``dt`` (controller,
estimators, scale ramps, track coasting) are differences of its own clock readings. Nothing in
an agent reads the world's clock or a Zenoh timestamp.

``local = offset_s + (1 + skew) * world`` [s], with ``world`` the world's (simulated or
``time.monotonic``) time [s]. Three ways to read it:

- :class:`ClockModel` is the pure mapping, used by the lock-step simulator to place each agent's
  ticks on world time and by tests.
- :class:`SimClock` is a clock the simulator drives: it sets world time, the agent reads local.
- :class:`WallClock` is the real process's clock over ``time.monotonic()``.

:class:`TickSchedule` gives the agent's successive tick times on its own clock.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from phalanx.scenario import AgentConfig


class ClockModel:
    """``local = offset_s + (1 + skew) * world``: a clock running ``skew`` fast, ``offset_s`` ahead.

    ``offset_s`` [s]; ``skew`` [dimensionless, e.g. 0.01 = 1 % fast], greater than -1.
    """

    __slots__ = ("offset_s", "skew", "_rate")

    def __init__(self, offset_s: float = 0.0, skew: float = 0.0):
        offset_s = float(offset_s)
        skew = float(skew)
        if not math.isfinite(offset_s):
            raise ValueError(f"clock offset_s {offset_s!r} must be a finite number of seconds")
        if not (math.isfinite(skew) and skew > -1.0):
            raise ValueError(f"clock skew {skew!r} must be greater than -1 (a clock that runs); use a few percent")
        self.offset_s = offset_s
        self.skew = skew
        self._rate = 1.0 + skew

    def local(self, world: float) -> float:
        """The local reading [s; this clock] at world time ``world`` [s; world clock]."""
        return self.offset_s + self._rate * world

    def world(self, local: float) -> float:
        """The world time [s; world clock] at which this clock reads ``local`` [s; this clock]."""
        return (local - self.offset_s) / self._rate

    def local_duration(self, world_dt: float) -> float:
        """A world-clock interval [s] as measured by this clock [s]."""
        return self._rate * world_dt

    def world_duration(self, local_dt: float) -> float:
        """A local interval [s; this clock] in world seconds [s]."""
        return local_dt / self._rate

    @classmethod
    def for_agent(cls, config: AgentConfig) -> ClockModel:
        """The clock of the robot ``config`` describes (its ``clock_offset_s`` and ``clock_skew``)."""
        return cls(config.clock_offset_s, config.clock_skew)

    def __repr__(self) -> str:
        return f"ClockModel(offset_s={self.offset_s!r}, skew={self.skew!r})"


class TickSchedule:
    """Successive tick times on the agent's own clock: ``t_k = k / rate_hz + phase_s + jitter_k``.

    ``jitter_k`` is drawn from a normal distribution with standard deviation ``jitter_s`` [s],
    clipped to ``+-max_jitter_fraction / 2`` of the period (default: +-0.45 period), so ticks
    never reorder: two successive ticks are always at least ``(1 - max_jitter_fraction)`` of a
    period apart. Jitter does not accumulate (each tick scatters about its nominal time).

    ``start_s`` [s; local clock]: the first tick is the first nominal tick ``k`` with
    ``k / rate_hz + phase_s >= start_s``. ``rng`` is the only source of randomness; it is not
    used when ``jitter_s`` is 0.
    """

    def __init__(
        self,
        rate_hz: float,
        jitter_s: float,
        phase_s: float,
        rng: np.random.Generator | None = None,
        *,
        start_s: float = 0.0,
        max_jitter_fraction: float = 0.9,
    ):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"tick rate_hz {rate_hz!r} must be a positive number of ticks per second")
        if not (math.isfinite(jitter_s) and jitter_s >= 0):
            raise ValueError(f"tick jitter_s {jitter_s!r} must be zero or more seconds")
        if not 0 <= max_jitter_fraction < 1:
            raise ValueError(f"max_jitter_fraction {max_jitter_fraction!r} must be in [0, 1) so ticks keep their order")
        if jitter_s > 0 and rng is None:
            raise ValueError("a jittery TickSchedule needs rng (a seeded np.random.Generator)")
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.jitter_s = float(jitter_s)
        self.phase_s = float(phase_s)
        self._rng = rng
        self._clip = 0.5 * max_jitter_fraction * self.period_s
        self._k = math.ceil((start_s - self.phase_s) * self.rate_hz - 1e-9)
        self._last = -math.inf

    @classmethod
    def for_agent(cls, config: AgentConfig, start_s: float, rng: np.random.Generator | None = None) -> TickSchedule:
        """The tick schedule of robot ``config`` (``rate_hz``, ``clock_jitter_s``, ``tick_phase_s``)
        from local time ``start_s`` [s; its clock]; ``rng`` defaults to one seeded from ``config.seed``."""
        if rng is None:
            rng = np.random.default_rng(config.seed)
        return cls(config.rate_hz, config.clock_jitter_s, config.tick_phase_s, rng, start_s=start_s)

    @property
    def index(self) -> int:
        """The nominal index ``k`` of the tick :meth:`next` returns next."""
        return self._k

    def nominal(self, k: int) -> float:
        """Tick ``k``'s time without jitter [s; local clock]."""
        return k * self.period_s + self.phase_s

    def next(self) -> float:
        """The next tick time [s; local clock]; strictly later than the previous one."""
        t = self.nominal(self._k)
        if self.jitter_s > 0:
            j = self._rng.normal(0.0, self.jitter_s)
            t += min(max(j, -self._clip), self._clip)
        self._k += 1
        if t <= self._last:  # only reachable through float rounding at huge k
            t = math.nextafter(self._last, math.inf)
        self._last = t
        return t


class SimClock:
    """An agent's clock driven by a simulator: it sets world time, the agent reads local time.

    ``now()`` [s; local clock]. ``sleep_until(local)`` advances world time to when the clock
    reads ``local`` (never backwards), so code written against a clock runs unchanged.
    """

    def __init__(self, model: ClockModel, world_s: float = 0.0):
        self.model = model
        self.world_s = float(world_s)

    def set_world(self, world_s: float) -> None:
        """Set the world time [s; world clock]."""
        self.world_s = float(world_s)

    def now(self) -> float:
        """The local time [s; this clock]."""
        return self.model.local(self.world_s)

    def sleep_until(self, local_s: float) -> bool:
        """Jump world time forward to local time ``local_s``; returns True (the target is reached)."""
        self.world_s = max(self.world_s, self.model.world(local_s))
        return True


class WallClock:
    """A real process's own clock: ``now() = offset_s + (1 + skew) * (monotonic() - start)`` [s].

    ``monotonic`` and ``sleep`` are injectable (defaults ``time.monotonic``, ``time.sleep``) so
    tests can drive it. ``start`` is the monotonic reading at construction.
    """

    def __init__(
        self,
        offset_s: float = 0.0,
        skew: float = 0.0,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.model = ClockModel(offset_s, skew)
        self._monotonic = monotonic
        self._sleep = sleep
        self._start = monotonic()

    def now(self) -> float:
        """The local time [s; this clock]."""
        return self.model.local(self._monotonic() - self._start)

    def sleep_until(self, local_s: float, max_sleep_s: float = 1.0) -> bool:
        """Sleep until this clock reads ``local_s`` [s; local], for at most ``max_sleep_s`` [s; wall].

        Returns at once if ``local_s`` is past. Returns True if the target time was reached,
        False if the bound cut the sleep short (call again; a loop stays responsive to shutdown).
        """
        wait = self.model.world_duration(local_s - self.now())
        if wait <= 0:
            return True
        if wait > max_sleep_s:
            self._sleep(max_sleep_s)
            return False
        self._sleep(wait)
        return True
