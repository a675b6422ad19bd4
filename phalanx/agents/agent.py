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

from phalanx import seeding
from phalanx.agents.actuation import Drive, FrictionCompensator
from phalanx.agents.circles import PerceptionParams
from phalanx.agents.controller import Controller, OperatorOutcome
from phalanx.agents.inputs import LINK_LOST, OperatorInput, ScanInput
from phalanx.agents.tracker import Perception
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import F32, Telemetry, VelocityCommand, pack_f32


class Agent:
    """Robot ``config.robot``: everything it knows is ``config`` and the messages it is given.

    ``timer`` is only used to measure the CPU time of a tick for telemetry (``compute_time``)
    [s] (default ``time.thread_time``: this thread's CPU time, blind to preemption); inject a
    fake one for deterministic telemetry. ``rng`` dithers where each friction-compensation pulse
    starts within its tick (default: :func:`phalanx.seeding.agent_dither` of ``config.seed``, so a
    seed gives the same run whichever loop hosts the agent).
    """

    def __init__(
        self,
        config: AgentConfig,
        *,
        timer: Callable[[], float] = time.thread_time,
        perception_params: PerceptionParams | None = None,
        rng: np.random.Generator | None = None,
    ):
        self.config = config
        self.perception = Perception(config, perception_params)
        self.controller = Controller(config)
        if rng is None:
            rng = seeding.agent_dither(config.seed)
        self.actuation = FrictionCompensator(
            config.friction_compensation_m_s, 1.0 / config.rate_hz, config.friction_pulse_min_s, rng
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
        self._drive = Drive(np.zeros(2))
        # the commands still to send after the tick's: (when [s; own clock], (vx, vy) [m/s])
        self._pending: list[tuple[float, tuple[float, float]]] = []
        self._seq = 0
        self._ticks = 0
        self.received: dict[str, int] = {}
        self.dropped = 0
        self.operator_refused: dict[str, int] = {}
        self.links: dict[str, str] = {}
        self._link_lost = False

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

    def note_links(self, links: dict[str, str]) -> None:
        """The state of each device link of the agent's port (``{"lidar": "ok", "motor": "lost"}``;
        empty for the Phalanx world). While any link is ``lost`` every tick commands zero
        velocity, and the tracks coast by that; the states go out in ``Telemetry.links``."""
        self.links = dict(links)
        self._link_lost = any(state == LINK_LOST for state in links.values())

    # ------------------------------------------------------------------ tick

    @property
    def velocity(self) -> np.ndarray:
        """The velocity (2,) [m/s; body frame] the last tick decided (a pulse's, even while it
        waits for its start)."""
        return self._drive.velocity.copy()

    @property
    def pulse_start(self) -> float | None:
        """When the delayed pulse decided at the last tick starts [s; own clock], ``None`` if
        there is none still to start."""
        if len(self._pending) == 2:
            return self._pending[0][0]
        return None

    @property
    def pulse_end(self) -> float | None:
        """When the pulse decided at the last tick ends [s; own clock]; ``None`` if the command
        is held or the stop has been sent."""
        return self._pending[-1][0] if self._pending else None

    @property
    def next_command_at(self) -> float | None:
        """When the loop is to send :meth:`next_command` [s; own clock] (a delayed pulse's start,
        then its stop), unless a tick comes first; ``None`` if there is nothing to send."""
        return self._pending[0][0] if self._pending else None

    def next_command(self, now: float) -> VelocityCommand:
        """The pulse's start or its stop, at ``now`` [s; own clock]."""
        _, (vx, vy) = self._pending.pop(0)
        seq = self._seq
        self._seq += 1
        return VelocityCommand(robot=self.config.robot, seq=seq, stamp=float(now), vx=vx, vy=vy)

    def tick(self, now: float, jitter_s: float = 0.0) -> tuple[VelocityCommand, Telemetry]:
        """One control step at ``now`` [s; own clock]: the command and what led to it.
        ``jitter_s`` [s]: how far the tick schedule put this tick from its nominal time (telemetry)."""
        t0 = self._timer()
        now = float(now)
        period = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        perception = self.perception
        # the tracks coast by what was commanded over the interval (a pulse: the part of it sent)
        perception.predict(self._drive.mean_velocity(period), period)
        if not self._scan_used and self._scan is not None:  # on_scan sets both
            perception.update(self._scan, self._scan_received)
            self._scan_used = True
        obs = perception.observe(now)
        out = self.controller.step(obs, now, period)
        if self._scan is None or self._link_lost:
            drive = Drive(np.zeros(2))
        else:
            drive = self.actuation.command(out.velocity, period)
        self._drive = drive
        u = drive.velocity
        pulse = (float(u[0]), float(u[1]))
        self._pending = []
        if drive.delay_s > 0.0:  # a stop now, the pulse at its start
            vx, vy = 0.0, 0.0
            self._pending.append((now + drive.delay_s, pulse))
        else:
            vx, vy = pulse
        if not math.isinf(drive.duration_s):
            self._pending.append((now + drive.delay_s + drive.duration_s, (0.0, 0.0)))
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
            tick=self._ticks,
            tick_jitter=float(jitter_s),
            links=dict(self.links),
        )
        self._ticks += 1
        return cmd, telemetry
