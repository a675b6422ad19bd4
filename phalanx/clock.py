"""Time, once for every process and both run modes.

A *timebase* is where time comes from: the machine's monotonic clock in a real process
(:class:`MonotonicTimebase`), or a number the lock-step simulator moves (:class:`SimTimebase`).
A :class:`Clock` is a process's own reading of its timebase, ``local = offset_s + (1 + skew) *
base`` [s]: the world server's clock has no offset or skew, every agent's has its own. Loops read
only their clock (``now()``, ``sleep_until(local)``); the host that runs them
(:func:`phalanx.loop.run_loops`) converts local times to the timebase with :meth:`Clock.base_time`.
So the same loop code runs on wall time and on simulated time.

Nothing in an agent reads the world's clock or a Zenoh timestamp: all of its ``dt`` are
differences of its own clock readings.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol


class Timebase(Protocol):
    """A source of time [s] that a host can wait on."""

    def now(self) -> float: ...

    def sleep_until(self, t: float, max_sleep_s: float) -> bool:
        """Wait until ``now() >= t``, at most ``max_sleep_s`` [s]; True if ``t`` was reached."""
        ...


class MonotonicTimebase:
    """Wall time: seconds of ``monotonic()`` since construction (``time.monotonic`` and
    ``time.sleep`` by default; inject both to drive it in tests)."""

    def __init__(self, *, monotonic: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self._monotonic = monotonic
        self._sleep = sleep
        self._start = monotonic()

    def now(self) -> float:
        return self._monotonic() - self._start

    def sleep_until(self, t: float, max_sleep_s: float = 1.0) -> bool:
        wait = t - self.now()
        if wait <= 0:
            return True
        if wait > max_sleep_s:
            self._sleep(max_sleep_s)
            return False
        self._sleep(wait)
        return True


class SimTimebase:
    """Simulated time: it moves only when the host moves it; waiting jumps there at once."""

    def __init__(self, t: float = 0.0):
        self.t = float(t)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float, max_sleep_s: float = math.inf) -> bool:
        """Jump forward to ``t`` (time never goes back); always reaches it."""
        self.t = max(self.t, float(t))
        return True


class ClockModel:
    """``local = offset_s + (1 + skew) * base``: a clock running ``skew`` fast, ``offset_s`` ahead.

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

    def local(self, base: float) -> float:
        """The local reading [s; this clock] at base time ``base`` [s]."""
        return self.offset_s + self._rate * base

    def base(self, local: float) -> float:
        """The base time [s] at which this clock reads ``local`` [s; this clock]."""
        return (local - self.offset_s) / self._rate

    def local_duration(self, base_dt: float) -> float:
        """A base interval [s] as measured by this clock [s]."""
        return self._rate * base_dt

    def base_duration(self, local_dt: float) -> float:
        """A local interval [s; this clock] in base seconds [s]."""
        return local_dt / self._rate

    def __repr__(self) -> str:
        return f"ClockModel(offset_s={self.offset_s!r}, skew={self.skew!r})"


class Clock:
    """A process's own clock over ``timebase``: ``now() = offset_s + (1 + skew) * timebase.now()``."""

    def __init__(self, timebase: Timebase, offset_s: float = 0.0, skew: float = 0.0):
        self.timebase = timebase
        self.model = ClockModel(offset_s, skew)

    def now(self) -> float:
        """The local time [s; this clock]."""
        return self.model.local(self.timebase.now())

    def base_time(self, local: float) -> float:
        """The timebase reading [s] at which this clock reads ``local`` [s; this clock]."""
        return self.model.base(local)

    def sleep_until(self, local: float, max_sleep_s: float = 1.0) -> bool:
        """Wait until this clock reads ``local`` [s], at most ``max_sleep_s`` [s; base].

        Returns at once if ``local`` is past. True if the target was reached, False if the bound
        cut the wait short (call again: a loop stays responsive to shutdown).
        """
        return self.timebase.sleep_until(self.model.base(local), max_sleep_s)


class WallClock(Clock):
    """A real process's own clock on its own monotonic timebase (started at construction)."""

    def __init__(
        self,
        offset_s: float = 0.0,
        skew: float = 0.0,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        super().__init__(MonotonicTimebase(monotonic=monotonic, sleep=sleep), offset_s, skew)


class SimClock(Clock):
    """A clock on the simulator's timebase (the world's simulated time)."""

    def __init__(self, timebase: SimTimebase, offset_s: float = 0.0, skew: float = 0.0):
        super().__init__(timebase, offset_s, skew)
