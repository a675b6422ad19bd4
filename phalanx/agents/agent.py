"""The robot agent: perception and controller on the robot's own clock, no I/O.

Its loop (:class:`phalanx.agents.process.AgentProcess`, hosted by the Zenoh process or the
lock-step simulator) feeds it decoded inputs (:mod:`phalanx.agents.inputs`, numpy arrays) with
the agent's own clock reading and calls :meth:`Agent.tick` on the agent's own schedule::

    agent = Agent(config)
    agent.on_scan(scan, now)           # keeps the newest scan only
    agent.on_operator(command, now)    # ignores seq <= the last accepted seq
    cmd, telemetry = agent.tick(now)   # VelocityCommand [m/s; body frame], Telemetry

Every ``now`` is the agent's own clock [s]; message stamps from other processes (the world's
scan stamps, Zenoh timestamps) are never used for control.

One tick: coast the tracks by the last command over the tick interval, associate the newest
scan if it has not been used yet, run the control law and the estimators, report.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from phalanx.agents.actuation import FrictionCompensator
from phalanx.agents.controller import Controller, OperatorOutcome
from phalanx.agents.inputs import OperatorInput, ScanInput
from phalanx.agents.perception import Perception, PerceptionParams
from phalanx.scenario import AgentConfig
from phalanx.wire.messages import F32, Telemetry, VelocityCommand, pack_f32


class Agent:
    """Robot ``config.robot``: everything it knows is ``config`` and the messages it is given.

    ``timer`` is only used to measure the CPU time of a tick for telemetry (``compute_time``)
    [s] (default ``time.thread_time``: this thread's CPU time, blind to preemption); inject a
    fake one for deterministic telemetry.
    """

    def __init__(
        self,
        config: AgentConfig,
        *,
        timer: Callable[[], float] = time.thread_time,
        perception_params: PerceptionParams | None = None,
    ):
        self.config = config
        self.perception = Perception(config, perception_params)
        self.controller = Controller(config)
        self.actuation = FrictionCompensator(
            config.friction_compensation_m_s, 1.0 / config.rate_hz, config.friction_pulse_min_s
        )
        self._timer = timer
        self._k = len(config.neighbors)
        self._neighbors = list(config.neighbors)
        self._estimates = list(bool(x) for x in config.estimates)
        self._estimates_arr = np.asarray(config.estimates, dtype=bool)
        self._scan: ScanInput | None = None
        self._scan_received = 0.0
        self._scan_used = True
        self._last_tick: float | None = None
        self._velocity = np.zeros(2)
        self._hold_s = math.inf
        self._pulse_end: float | None = None
        self._seq = 0
        self.received: dict[str, int] = {}
        self.dropped = 0
        self.operator_refused: dict[str, int] = {}

    # ------------------------------------------------------------------ inputs

    def on_scan(self, msg: ScanInput, now: float) -> None:
        """Keep ``msg`` (received at ``now`` [s; own clock]) as the newest scan if it is this robot's.

        A scan for another robot counts as dropped (the decoder has already checked that its
        arrays fit together). "Newer" is arrival order (a restarted world may start its ``seq``
        again).
        """
        if msg.robot != self.config.robot:
            self.dropped += 1
            return
        self._scan = msg
        self._scan_received = float(now)
        self._scan_used = False

    def on_operator(self, msg: OperatorInput, now: float) -> OperatorOutcome:
        """Accept an operator command at ``now`` [s; own clock] unless stale; a command that does
        not fit this robot (its id, neighbour ids, array lengths) counts as dropped, and as
        refused for ``mismatch`` in telemetry."""
        outcome = self.controller.accept_operator(msg, now)
        if outcome is OperatorOutcome.MISMATCH:
            self.dropped += 1
            self.note_operator_refused("mismatch")
        return outcome

    def note_operator_refused(self, reason: str) -> None:
        """Count one operator sample not taken, for ``reason`` (``mismatch``, or the decoder's:
        ``non_finite``, ``schema``, ...), reported in ``Telemetry.operator_refused``."""
        self.operator_refused[reason] = self.operator_refused.get(reason, 0) + 1

    def note_received(self, key_suffix: str) -> None:
        """Count one message received on ``key_suffix`` (e.g. ``"scan/3"``) for telemetry."""
        self.received[key_suffix] = self.received.get(key_suffix, 0) + 1

    def note_dropped(self) -> None:
        """Count one malformed message the transport dropped."""
        self.dropped += 1

    # ------------------------------------------------------------------ tick

    @property
    def velocity(self) -> np.ndarray:
        """The last commanded velocity (2,) [m/s; body frame]."""
        return self._velocity.copy()

    @property
    def pulse_end(self) -> float | None:
        """When the pulse sent at the last tick ends [s; own clock]: the loop sends
        :meth:`end_pulse` then, unless a tick comes first. ``None`` if the command is held."""
        return self._pulse_end

    def end_pulse(self, now: float) -> VelocityCommand:
        """The stop that ends a friction-compensation pulse, at ``now`` [s; own clock]."""
        self._pulse_end = None
        seq = self._seq
        self._seq += 1
        return VelocityCommand(robot=self.config.robot, seq=seq, stamp=float(now), vx=0.0, vy=0.0)

    def tick(self, now: float) -> tuple[VelocityCommand, Telemetry]:
        """One control step at ``now`` [s; own clock]: the command and what led to it."""
        t0 = self._timer()
        now = float(now)
        period = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        perception = self.perception
        # the tracks coast by what was commanded over the interval (a pulse: part of it)
        held = 1.0 if period <= 0.0 else min(self._hold_s, period) / period
        perception.predict(self._velocity * held, period)
        if not self._scan_used and self._scan is not None:  # on_scan sets both
            perception.update(self._scan, self._scan_received)
            self._scan_used = True
        obs = perception.observe(now)
        out = self.controller.step(obs, now, period)
        if self._scan is None:
            u, hold = np.zeros(2), math.inf
        else:
            drive = self.actuation.command(out.velocity, period)
            u, hold = drive.velocity, drive.duration_s
        self._velocity = u
        self._hold_s = hold
        self._pulse_end = None if math.isinf(hold) else now + hold
        vx, vy = float(u[0]), float(u[1])
        seq = self._seq
        self._seq += 1
        measured = obs.measured
        zero = np.zeros(self._k, dtype=F32)
        ranges = np.where(measured, obs.rho, zero)
        bearings = np.where(measured, obs.bearing, zero)
        errors = np.where(measured, out.errors, zero)
        muhat = np.where(self._estimates_arr, self.controller.muhat, zero)
        scan = self._scan
        compute = self._timer() - t0
        cmd = VelocityCommand(robot=self.config.robot, seq=seq, stamp=now, vx=vx, vy=vy)
        telemetry = Telemetry(
            robot=self.config.robot,
            seq=seq,
            stamp=now,
            tick_period=period,
            compute_time=compute,
            scan_seq=-1 if scan is None else scan.seq,
            scan_age=0.0 if scan is None else now - self._scan_received,
            neighbors=list(self._neighbors),
            ranges=pack_f32(ranges),
            bearings=pack_f32(bearings),
            errors=pack_f32(errors),
            muhat=pack_f32(muhat),
            estimates=list(self._estimates),
            tracked=obs.tracked.tolist(),
            scale=out.scale,
            vx=vx,
            vy=vy,
            operator_seq=self.controller.operator_seq,
            received=dict(self.received),
            dropped=self.dropped,
            operator_state=self.controller.operator_state(now),
            operator_refused=dict(self.operator_refused),
            operator_clamped=self.controller.clamped,
        )
        return cmd, telemetry
