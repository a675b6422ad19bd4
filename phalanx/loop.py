"""One loop, two hosts: the event loop that runs every Phalanx process loop.

A *loop* (the world server, an agent, the operator keeper, a script player) is an object that
says when it next wants to run, on its own clock, and does its work when woken::

    loop.clock         # phalanx.clock.Clock: its own clock
    loop.next_wake()   # [s; loop.clock] when it wants to run next
    loop.wake()        # do what is due at loop.clock.now()
    loop.priority      # order among loops due at the same instant (lower first)
    loop.reactive      # True if input can move next_wake() earlier (the world: a new command)

:func:`run_loops` runs any number of them on one timebase. On wall time
(:class:`phalanx.clock.MonotonicTimebase`) it sleeps until the earliest wake-up, in bounded
steps so that a reactive loop's input and a stop request are noticed; on simulated time
(:class:`phalanx.clock.SimTimebase`) the same code jumps from one wake-up to the next, so the
lock-step simulator and the real processes run the same loop objects. Messages travel through
a transport (:mod:`phalanx.wire.transport`) in both cases.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections.abc import Callable, Sequence
from typing import Protocol

from phalanx.clock import Clock, Timebase


class Loop(Protocol):
    clock: Clock
    priority: int
    reactive: bool

    def next_wake(self) -> float: ...

    def wake(self) -> None: ...


def run_loops(  # noqa: C901 - the one scheduler: wall and simulated time, stop, until and reactive wake-ups share its loop
    loops: Sequence[Loop],
    timebase: Timebase,
    *,
    stop: threading.Event | None = None,
    until: float | None = None,
    max_sleep_s: float = 0.25,
    on_error: Callable[[Loop, Exception], None] | None = None,
) -> None:
    """Wake each loop at its time until ``stop`` is set or the timebase passes ``until`` [s]
    (without ``until``: until no loop has anything due, ``next_wake() == inf``).

    Loops due at the same instant run in ``priority`` order, then in the order given, so a
    simulated run is deterministic. Wake-ups never go back in time: a loop that asks for a time
    already past runs now. ``max_sleep_s`` [s] bounds one wait on wall time (how soon a stop or
    a reactive loop's input is noticed). ``on_error(loop, exc)`` handles an exception from a
    wake-up (a real process logs it and goes on); without it the exception propagates.
    """
    versions = [0] * len(loops)
    heap: list[tuple[float, int, int, int]] = []
    reactive = [i for i, loop in enumerate(loops) if loop.reactive]

    def schedule(i: int) -> None:
        versions[i] += 1
        t = max(loops[i].clock.base_time(loops[i].next_wake()), timebase.now())
        heapq.heappush(heap, (t, loops[i].priority, i, versions[i]))

    for i in range(len(loops)):
        schedule(i)
    while heap and not (stop is not None and stop.is_set()):
        t, _, i, version = heap[0]
        if version != versions[i]:
            heapq.heappop(heap)
            continue
        if t == math.inf and until is None:  # nothing will ever be due again
            return
        if until is not None and t > until:
            if timebase.sleep_until(until, max_sleep_s):
                return
            for j in reactive:
                schedule(j)
            continue
        if not timebase.sleep_until(t, max_sleep_s):
            for j in reactive:  # input may have arrived while we waited
                schedule(j)
            continue
        heapq.heappop(heap)
        try:
            loops[i].wake()
        except Exception as exc:
            if on_error is None:
                raise
            on_error(loops[i], exc)
        schedule(i)
        for j in reactive:
            if j != i:
                schedule(j)
