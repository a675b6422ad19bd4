"""Each agent's tick schedule on its own clock: period, phase and jitter.

The clock itself (offset, skew; wall or simulated) is :mod:`phalanx.clock`. Every agent keeps
time on its own clock and nowhere else: all of its ``dt`` (controller, estimators, scale ramps,
track coasting) are differences of its own clock readings.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from phalanx import seeding

if TYPE_CHECKING:
    from phalanx.scenario.agent_config import AgentConfig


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
        from local time ``start_s`` [s; its clock]; ``rng`` defaults to its tick-jitter stream
        (:func:`phalanx.seeding.agent_ticks` of ``config.seed``), the same in both run modes."""
        if rng is None:
            rng = seeding.agent_ticks(config.seed)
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
        return self.next_with_jitter()[0]

    def next_with_jitter(self) -> tuple[float, float]:
        """``(time, jitter)`` of the next tick [s; local clock]: its time, strictly later than
        the previous one, and how far that is from its nominal time (the clipped draw)."""
        nominal = self.nominal(self._k)
        t = nominal
        if self.jitter_s > 0 and self._rng is not None:  # __init__ requires rng when jittery
            j = self._rng.normal(0.0, self.jitter_s)
            t += min(max(j, -self._clip), self._clip)
        self._k += 1
        if t <= self._last:  # only reachable through float rounding at huge k
            t = math.nextafter(self._last, math.inf)
        self._last = t
        return t, t - nominal
