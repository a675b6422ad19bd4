"""The world server loop: the world model run on its own clock, publishing what it produces.

:class:`WorldServer` is a loop (:mod:`phalanx.loop`) and knows nothing of Zenoh: it takes a
transport (:mod:`phalanx.wire.transport`) and a clock (:mod:`phalanx.clock`). ``phalanx world``
(:mod:`phalanx.runtime.world`) hosts it over Zenoh on wall time; ``phalanx sim`` hosts the same
object on an in-memory bus and simulated time. Commands arrive on ``cmd/*`` (from any thread),
are decoded and validated like every sample, and are applied from the next physics tick on; the
loop never waits for an agent, so a slow, missing or misbehaving agent cannot slow the world
down (its robot just stops when the motor watchdog fires).

The world wakes when a scan completes, when truth or world/meta is due, and as soon as a
command is pending; physics between wake-ups is integrated exactly by the model. With a
``snapshot_path`` it writes the world's state there every ``snapshot_period_s`` [s; world time]
so that a restarted world resumes where this one was.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from phalanx import roles
from phalanx.clock import Clock
from phalanx.loop import Loop, run_loops
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Message, Truth, VelocityCommand
from phalanx.wire.transport import Transport
from phalanx.world.model import World

log = logging.getLogger("phalanx.world")


@dataclass
class WorldStats:
    """What the loop did, for its stop line and for tests."""

    steps: int = 0
    late_steps: int = 0
    max_lag_s: float = 0.0
    scans: int = 0
    truths: int = 0
    commands: int = 0
    dropped: int = 0
    commands_by_robot: dict[int, int] = field(default_factory=dict)


class WorldServer:
    """Runs ``world`` on ``clock`` and publishes what it produces on ``transport``.

    Each finished scan goes out on ``scan/<robot>`` only; ``truth`` at ``truth_rate_hz`` and
    ``world/meta`` every ``meta_period_s`` [s] are for the recorder; ``world/shape`` (the desired
    shape and limits, no truth) every ``shape_period_s`` [s] is for the operator. A wake-up later than one
    physics period [s] after its time counts as a late step (a stalled machine).
    """

    priority = 0
    reactive = True

    def __init__(
        self,
        world: World,
        transport: Transport,
        clock: Clock,
        *,
        physics_rate_hz: float,
        truth_rate_hz: float,
        meta_period_s: float = 5.0,
        shape_period_s: float = 1.0,
        snapshot_path: Path | None = None,
        snapshot_period_s: float = 1.0,
    ):
        self.world = world
        self.fleet = world.fleet
        self.robots = set(world.robot_ids)
        self.transport = transport
        self.clock = clock
        self.decoder = decoder_for_kind("cmd", self.fleet)
        self.dt = 1.0 / physics_rate_hz
        self.truth_period = 1.0 / truth_rate_hz
        self.meta_period = meta_period_s
        self.shape_period = shape_period_s
        self.stats = WorldStats()
        self._lock = threading.Lock()
        self._pending: dict[int, VelocityCommand] = {}
        self._scan_keys = {r: keys.scan(self.fleet, r) for r in self.robots}
        self._truth_key = keys.truth(self.fleet)
        self._meta_key = keys.world_meta(self.fleet)
        self._shape_key = keys.world_shape(self.fleet)
        self._origin = clock.now() - world.time  # clock reading at world time 0
        self._next_truth = world.time
        self._next_meta = world.time
        self._next_shape = world.time
        self._scheduled = clock.now()
        self._extra_dropped = 0
        self.snapshot_path = None if snapshot_path is None else Path(snapshot_path)
        self.snapshot_period = snapshot_period_s
        self._next_snapshot = world.time
        roles.subscribe(roles.WORLD, transport, self.fleet, {"cmd": self.receive})

    # ------------------------------------------------------------ input (any thread)

    def receive(self, key: str, payload: bytes) -> None:
        """A sample on ``cmd/*``: keep the newest valid command per robot; drop anything else."""
        try:
            msg = self.decoder.decode(key, payload)
        except Exception:  # noqa: BLE001 - the decoder must not raise; a process must not die of a payload
            msg = None
            with self._lock:
                self._extra_dropped += 1
        if msg is None:
            return
        if not isinstance(msg, VelocityCommand) or msg.robot not in self.robots:
            with self._lock:
                self._extra_dropped += 1
            return
        with self._lock:
            self._pending[msg.robot] = msg

    @property
    def dropped(self) -> int:
        """Malformed or mislabelled command samples dropped so far."""
        return self.decoder.dropped + self._extra_dropped

    # ------------------------------------------------------------ the loop

    def next_wake(self) -> float:
        """Now if a command is pending, else the next scan completion, truth or meta [s; clock]."""
        with self._lock:
            pending = bool(self._pending)
        if pending:
            t = self.clock.now()
        else:
            t = self._origin + min(self.world.next_scan_time(), self._next_truth, self._next_meta, self._next_shape)
        self._scheduled = t
        return t

    def wake(self) -> None:
        now = self.clock.now()
        lag = now - self._scheduled
        if lag > self.dt:
            self.stats.late_steps += 1
            self.stats.max_lag_s = max(self.stats.max_lag_s, lag)
        # never short of the time woken for (a clock read a hair early must still finish that scan)
        self.step(max(now, self._scheduled) - self._origin)

    def step(self, until: float) -> int:
        """Advance the world to ``until`` [s; world time], publish, then apply the pending commands.

        Returns the number of scans published.
        """
        scans = self.world.advance(until)
        for scan in scans:
            self._put(self._scan_keys[scan.robot], scan)
        self.stats.scans += len(scans)
        with self._lock:
            pending, self._pending = self._pending, {}
        for cmd in pending.values():
            self.world.apply_command(cmd)
            self.stats.commands += 1
            self.stats.commands_by_robot[cmd.robot] = self.stats.commands_by_robot.get(cmd.robot, 0) + 1
        t = self.world.time
        if t + 1e-9 >= self._next_truth:
            dropped = self.dropped
            self.stats.dropped = dropped
            self._put(self._truth_key, _with_dropped(self.world.truth(), dropped))
            self.stats.truths += 1
            self._next_truth += self.truth_period
            if self._next_truth <= t:  # far behind (a stall): resume on the grid ahead
                self._next_truth = (np.floor(t / self.truth_period + 1e-6) + 1) * self.truth_period
        if t + 1e-9 >= self._next_meta:
            self._put(self._meta_key, self.world.meta())
            self._next_meta = t + self.meta_period
        if t + 1e-9 >= self._next_shape:
            self._put(self._shape_key, self.world.fleet_shape())
            self._next_shape = t + self.shape_period
        if self.snapshot_path is not None and t + 1e-9 >= self._next_snapshot:
            self.write_snapshot()
            self._next_snapshot = t + self.snapshot_period
        self.stats.steps += 1
        return len(scans)

    def write_snapshot(self) -> None:
        """Write the world's state (:meth:`World.snapshot`) to ``snapshot_path``, atomically
        (a restarted world resumes from it: ``phalanx world --resume FILE``)."""
        if self.snapshot_path is None:
            return
        tmp = self.snapshot_path.with_name(self.snapshot_path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(self.world.snapshot()))
            os.replace(tmp, self.snapshot_path)
        except OSError as exc:  # a full disk must not stop the physics
            log.warning("world snapshot failed path=%s error=%s", self.snapshot_path, exc)

    def _put(self, key: str, msg: Message) -> None:
        try:
            self.transport.publish(key, encode(msg))
        except Exception as exc:  # noqa: BLE001 - a transport hiccup must not stop the physics
            log.warning("world publish failed key=%s error=%s", key, exc)

    def run(self, stop: threading.Event, duration_s: float | None = None, beside: Sequence[Loop] = ()) -> WorldStats:
        """Run on this clock's timebase until ``stop`` is set (or ``duration_s`` [s] have passed).

        ``beside``: loops the host runs on the same timebase (a network model's deliveries).
        """
        timebase = self.clock.timebase
        until = None if duration_s is None else timebase.now() + duration_s
        run_loops([*beside, self], timebase, stop=stop, until=until, max_sleep_s=self.dt, on_error=_log_error)
        return self.stats


def _log_error(loop: Loop, exc: Exception) -> None:
    log.error("world step failed: %s", exc, exc_info=exc)


def _with_dropped(truth: Truth, dropped: int) -> Truth:
    return msgspec.structs.replace(truth, dropped=int(dropped))
