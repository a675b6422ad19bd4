"""The operator's loops: the keeper that holds the command in force, and the script player.

The only operator traffic is ``op/K``: each robot gets its own :class:`OperatorCommand`. The
state lives on the wire:

- :class:`CommandKeeper` subscribes ``op/*``, keeps the newest command of every robot (largest
  ``seq``) and, as a loop, republishes it every ``period_s``, so an agent that starts late or
  restarts gets the command in force within a second without hearing from any other agent. A
  republished command keeps its ``seq`` (agents ignore it) but carries the scale reached so far
  (:func:`phalanx.core.motion.scale_ramp`), so a late joiner starts a ramp where the others are.
  The keeper follows every command as the robots execute it (the fleet's
  :class:`~phalanx.core.limits.Limits`: :meth:`~phalanx.core.limits.Limits.ramp_from` for the
  scale, :meth:`~phalanx.core.limits.Limits.clamp` for the motion), so what it republishes and
  what :meth:`CommandKeeper.current` says is in force are the clamped command, not what was asked.
  If it has heard nothing ``listen_s`` after it starts, it puts a stop at scale 1 in force;
  :meth:`CommandKeeper.hold_restored` puts the restored command in force held (stopped, the scale
  where it was), never moving, after a restart.
- :class:`OperatorLink` learns the command in force from a keeper (the shape motion comes back
  exactly from the sigmas, :meth:`OperatorModel.motion`), and publishes every robot its new
  command with a larger ``seq``.
- :class:`ScriptPlayer` (a loop) sends each change of a timed script at its time.

All of them take their transport and clock as arguments: ``phalanx operator`` hosts them over
Zenoh on wall time (:mod:`phalanx.runtime.operator`), ``phalanx sim`` on the in-memory bus.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from phalanx import roles
from phalanx.clock import Clock
from phalanx.core.motion import scale_ramp
from phalanx.operator.commands import OperatorModel, ScriptTimeline, ShapeMotion, clamped
from phalanx.scenario.schema import ScriptStep
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import F32, SEQ_MODULUS, FleetShape, OperatorCommand, seq_after, seq_newer
from phalanx.wire.transport import Transport

log = logging.getLogger("phalanx.operator")


def clock_ms() -> int:
    """The operator's own wall clock [ms since the epoch, modulo ``2**53``]: seeds the sequence
    numbers of new commands."""
    return (time.time_ns() // 1_000_000) % SEQ_MODULUS


RESTART_HOLD = "hold after keeper restart"
"""The label of what a restarted keeper puts in force: the command it restored, stopped."""


@dataclass
class _Held:
    cmd: OperatorCommand
    since: float  # [s; keeper's clock] when this seq was first heard
    ramp: tuple[float, float, float]  # the scale ramp the robots execute: start, target, rate [1/s]

    def scale_at(self, now: float) -> float:
        return scale_ramp(*self.ramp, now - self.since)[0]

    def as_executed(self, now: float) -> OperatorCommand:
        """The command with the scale reached at ``now`` and the ramp the robots execute."""
        start, target, rate = self.ramp
        return msgspec.structs.replace(self.cmd, scale=self.scale_at(now), scale_target=target, scale_rate=rate)


class CommandKeeper:
    """Holds the newest command of every robot of ``model``'s fleet and republishes it.

    ``receive(key, payload)`` (subscribed to ``op/*``) may run on any thread. As a loop it
    republishes every ``period_s`` [s]; pass ``period_s=None`` for a keeper that only listens
    (the one-shot verbs).
    """

    priority = 1
    reactive = False

    def __init__(
        self,
        model: OperatorModel,
        transport: Transport,
        clock: Clock,
        *,
        period_s: float | None = 0.5,
        listen_s: float = 0.0,
        seq_clock: Callable[[], int] = clock_ms,
    ):
        self.model = model
        self.fleet = model.fleet
        self.robots = list(model.robot_ids)
        self.transport = transport
        self.clock = clock
        self.period_s = period_s
        self.decoder = decoder_for_kind("op", self.fleet)
        self.link = OperatorLink(model, self, transport, seq_clock=seq_clock)
        self._held: dict[int, _Held] = {}
        self._lock = threading.Lock()
        self._next = clock.now() + listen_s
        self._started = False
        self.dropped = 0
        self.republished = 0
        roles.subscribe(roles.KEEPER, transport, self.fleet, {"op": self.receive})

    def fits(self, msg: OperatorCommand) -> bool:
        """Whether a robot would take ``msg`` at all: its neighbours (any order), one sigma per
        neighbour in each array, a scale and target above zero. The keeper holds nothing a robot
        refuses: republished with its scale clamped, a refused command would become one it takes."""
        nbrs = self.model.neighbors(msg.robot)
        if sorted(msg.neighbors) != sorted(nbrs) or not (msg.scale > 0 and msg.scale_target > 0):
            return False
        arrays = (msg.sigma_translation, msg.sigma_rotation, msg.sigma_scaling)
        return all(len(a) == F32.itemsize * len(nbrs) for a in arrays)

    def receive(self, key: str, payload: bytes) -> None:
        msg = self.decoder.decode(key, payload)
        if not isinstance(msg, OperatorCommand) or msg.robot not in self.robots or not self.fits(msg):
            self.dropped += 1
            return
        now = self.clock.now()
        lim = self.model.limits
        with self._lock:
            held = self._held.get(msg.robot)
            if held is None or seq_newer(msg.seq, held.cmd.seq):
                s_now = None if held is None else held.scale_at(now)
                ramp = lim.ramp_from(s_now, msg.scale, msg.scale_target, msg.scale_rate)
                self._held[msg.robot] = _Held(msg, now, ramp)

    def in_force(self) -> dict[int, OperatorCommand]:
        """Every robot's command in force as the robots execute it now (the scale reached, the
        clamped ramp)."""
        now = self.clock.now()
        with self._lock:
            return {r: h.as_executed(now) for r, h in self._held.items()}

    def current(self) -> ShapeMotion | None:
        """The shape motion in force as the robots execute it (cut down to the limits, the scale
        where it is now), or None if nothing has been heard."""
        held = self.in_force()
        motion = self.model.motion(held) if held else None
        return None if motion is None else clamped(motion, self.model.limits)

    def republish(self, now: float) -> int:
        """Publish every command in force, its scale evaluated at ``now`` [s; keeper's clock]."""
        with self._lock:
            cmds = [h.as_executed(now) for h in self._held.values()]
        for cmd in cmds:
            self.transport.publish(keys.op(self.fleet, cmd.robot), encode(cmd))
        self.republished += len(cmds)
        return len(cmds)

    def hold_restored(self) -> int | None:
        """After a restart: put the restored command in force held, not moving (translation and
        rotation stopped, the scale where it is, no ramp), with a new ``seq``, so no robot moves
        until an operator sends a new command. Returns the seq, or None if nothing was restored."""
        motion = self.current()
        if motion is None:
            return None
        was = motion.label.removesuffix(" (clamped)")
        label = was if was.startswith(RESTART_HOLD) else f"{RESTART_HOLD} (was {was})"
        return self.link.send(ShapeMotion(scale=motion.scale, scale_target=motion.scale, label=label))

    # ------------------------------------------------------------ the loop

    def next_wake(self) -> float:
        return self._next if self.period_s is not None else math.inf

    def wake(self) -> None:
        now = self.clock.now()
        if not self._started:
            self._started = True
            if not self.in_force():
                self.link.send(ShapeMotion())
            log.info(
                "operator keeper started fleet=%s robots=%d period_s=%g", self.fleet, len(self.robots), self.period_s
            )
        else:
            self.republish(now)
        self._next = now + self.period_s if self.period_s is not None else math.inf


class OperatorLink:
    """The operator's side of the wire: learn the command in force, publish new ones.

    ``keeper`` collects what is heard on ``op/*``; ``seq_clock()`` [ms] seeds new sequence
    numbers (the wall clock, so commands from successive processes grow). A new seq is the
    clock if that is newer (:func:`~phalanx.wire.messages.seq_newer`) than every seq heard or
    sent, else the one after the newest: a seq planted far ahead (even ``2**53 - 1``) is followed
    by its successor, modulo ``2**53``, and never locks the fleet.
    """

    def __init__(
        self,
        model: OperatorModel,
        keeper: CommandKeeper,
        transport: Transport,
        *,
        seq_clock: Callable[[], int] = clock_ms,
    ):
        self.model = model
        self.keeper = keeper
        self.transport = transport
        self.seq_clock = seq_clock
        self.last_seq: int | None = None

    def wait_for_state(self, timeout_s: float, sleep: Callable[[float], None] = time.sleep) -> ShapeMotion | None:
        """Listen up to ``timeout_s`` [s; wall] until every robot's command in force has been heard."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.keeper.in_force()) == len(self.model.robot_ids):
                break
            sleep(0.05)
        return self.current()

    def current(self) -> ShapeMotion | None:
        return self.keeper.current()

    def send(self, motion: ShapeMotion) -> int:
        """Publish ``motion`` to every robot with a fresh sequence number; returns it.

        The seq is newer than every seq in force. Seqs planted half the serial range apart
        (possible with the operator's credentials) may leave no seq newer than all of them; then
        a robot whose seq in force the common one is not newer than gets the successor of its own
        (so no robot stays locked on a planted command), and the common seq is returned."""
        held = {r: c.seq for r, c in self.keeper.in_force().items()}
        seen = list(held.values())
        if self.last_seq is not None:
            seen.append(self.last_seq)
        clock = int(self.seq_clock()) % SEQ_MODULUS
        seq = clock if all(seq_newer(clock, s) for s in seen) else seq_after(*seen)
        self.last_seq = seq
        for robot in self.model.robot_ids:
            own = held.get(robot)
            cmd = self.model.command(robot, motion, seq if seq_newer(seq, own) else seq_after(own or 0))
            payload = encode(cmd)
            key = keys.op(self.model.fleet, cmd.robot)
            self.transport.publish(key, payload)
            self.keeper.receive(key, payload)
        log.info("operator sent %s seq=%d robots=%d", motion.label, seq, len(self.model.robot_ids))
        return seq


class ScriptPlayer:
    """A loop that sends each change of a timed script at its time [s; script time].

    The script's clock: with ``world`` (a transport; the scenario's own script, as ``phalanx
    sim`` and ``phalanx up`` play it) its 0 s is **world time 0**, the moment the world's physics
    starts, in both run modes. The player learns it from the world's ``world/shape`` (stamped
    with world time, published every second): the origin is the earliest ``arrival - stamp`` on
    the player's clock. Until then it sends nothing; a change whose time has passed when it
    learns the origin is sent at once, in order (logged with how late), unless ``resume``: a
    restarted keeper's player skips the changes the world's time has passed, whose commands the
    keeper restored. Without ``world`` (``phalanx operator play FILE``) its 0 s is
    ``start_after_s`` [s] after construction.

    It starts from the motion in force at its first change (``link.current()``, else stop). A
    change at 0 s is sent only if the script has a step at 0 s. Each change is logged::

        operator script change at_s=10.000 world_s=10.004 label=translate
    """

    priority = 1
    reactive = True  # learning the world's origin moves its next wake-up

    def __init__(
        self,
        link: OperatorLink,
        steps: list[ScriptStep],
        clock: Clock,
        *,
        start_after_s: float = 0.0,
        world: Transport | None = None,
        resume: bool = False,
    ):
        self.link = link
        self.steps = list(steps)
        self.clock = clock
        self.resume = resume
        self._lock = threading.Lock()
        self._t0: float | None = None if world is not None else clock.now() + start_after_s
        self._timeline: ScriptTimeline | None = None
        starts_at_zero = any(s.at_s == 0.0 for s in self.steps)
        timeline = ScriptTimeline(self.steps)
        self._times = [t for t in timeline.change_times() if t > 0.0 or starts_at_zero]
        self.sent = 0
        self.sent_at: list[tuple[float, float]] = []
        """``(script time, world time)`` [s] of each change sent: when it was due and when it went."""
        if world is not None:
            self._shape_decoder = decoder_for_kind("world/shape", link.model.fleet)
            roles.subscribe(roles.PLAYER, world, link.model.fleet, {"world/shape": self._on_shape})

    @property
    def origin(self) -> float | None:
        """The player's clock reading at script time 0 [s], None until known."""
        return self._t0

    def _on_shape(self, key: str, payload: bytes) -> None:
        msg = self._shape_decoder.decode(key, payload)
        if not isinstance(msg, FleetShape):
            return
        origin = self.clock.now() - msg.stamp
        with self._lock:
            first = self._t0 is None
            self._t0 = origin if self._t0 is None else min(self._t0, origin)
            if first and self.resume:
                self.sent = sum(1 for t in self._times if t < msg.stamp)
                log.info("operator script resumed at_s=%.1f changes_done=%d", msg.stamp, self.sent)

    @property
    def done(self) -> bool:
        return self.sent >= len(self._times)

    def next_wake(self) -> float:
        with self._lock:
            if self.done or self._t0 is None:
                return math.inf
            return self._t0 + self._times[self.sent]

    def wake(self) -> None:
        with self._lock:
            if self.done or self._t0 is None:
                return
            t0 = self._t0
        if self._timeline is None:
            self._timeline = ScriptTimeline(self.steps, initial=self.link.current() or ShapeMotion())
        t = self._times[self.sent]
        motion = self._timeline.motion_at(t)
        self.link.send(motion)
        self.sent += 1
        now = self.clock.now() - t0
        self.sent_at.append((t, now))
        log.info("operator script change at_s=%.3f world_s=%.3f label=%s", t, now, motion.label)


def describe(motion: ShapeMotion | None) -> str:
    if motion is None:
        return "no command in force (is `phalanx operator serve` running?)"
    return (
        f"vx={motion.vx:g} m/s vy={motion.vy:g} m/s omega={math.degrees(motion.omega):g} deg/s "
        f"scale={motion.scale:g} target={motion.scale_target:g} rate={motion.scale_rate:g} 1/s "
        f"label={motion.label!r}"
    )
