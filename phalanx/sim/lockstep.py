"""The whole fleet in one process, lock-stepped on simulated time: the same loops as ``up``.

``phalanx sim`` builds (:func:`phalanx.build.build_lockstep`) the very loop objects the
distributed runtime hosts in separate processes (:class:`~phalanx.world.loop.WorldServer`, one
:class:`~phalanx.agents.process.AgentProcess` per robot, the operator's
:class:`~phalanx.operator.keeper.CommandKeeper` and :class:`~phalanx.operator.keeper.ScriptPlayer`),
connects them through an :class:`~phalanx.sim.bus.InMemoryBus` that carries encoded bytes to
validating decoders exactly as Zenoh does, and runs them with :func:`phalanx.loop.run_loops` on
a :class:`~phalanx.clock.SimTimebase`. Every agent ticks on its own clock (offset, skew, jitter,
phase), so the run is as asynchronous as the real one, and deterministic for a seed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from phalanx import roles
from phalanx.build import TransportFor, build_lockstep
from phalanx.clock import SimClock, SimTimebase
from phalanx.loop import run_loops
from phalanx.network.model import LinkStats, NetworkedTransports, network_stats
from phalanx.recording import Recording
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.sim.recorder import InlineRecorder, MemoryRecorder, ProcessRecorder
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.transport import Transport

log = logging.getLogger("phalanx.sim")


@dataclass
class SimResult:
    """What a lock-step run did: simulated duration [s], counts, the recording path, and the
    :class:`~phalanx.recording.Recording` of what was recorded (as reading the file back gives it)."""

    duration_s: float
    ticks: dict[int, int] = field(default_factory=dict)
    scans: int = 0
    dropped: int = 0
    recording: Path | None = None
    recorded: Recording | None = None
    network: dict[str, LinkStats] = field(default_factory=dict)


class RecordingSink:
    """Everything on the bus, stamped with the simulated time of delivery [ns] after
    ``epoch_s`` [s; Unix time], into ``recorder`` (:mod:`phalanx.sim.recorder`)."""

    def __init__(
        self, recorder: InlineRecorder | ProcessRecorder | MemoryRecorder, timebase: SimTimebase, epoch_s: float = 0.0
    ):
        self.recorder = recorder
        self.timebase = timebase
        self.epoch_ns = int(round(epoch_s * 1e9))

    def receive(self, key: str, payload: bytes) -> None:
        self.recorder.record(key, payload, self.epoch_ns + int(round(self.timebase.now() * 1e9)))


class Progress:
    """A loop that reports ``progress(t, duration)`` every simulated second."""

    priority = 3
    reactive = False

    def __init__(self, clock: SimClock, duration: float, report: Callable[[float, float], None]):
        self.clock = clock
        self.duration = duration
        self.report = report
        self._next = 0.0

    def next_wake(self) -> float:
        return self._next

    def wake(self) -> None:
        self.report(self.clock.now(), self.duration)
        self._next += 1.0


def run_lockstep(  # noqa: C901 - the run's set-up and teardown in order: recorder inline or beside, loops, progress, finish or abort
    scenario: Scenario,
    duration_s: float | None = None,
    out: Path | str | None = None,
    include_scans: bool = False,
    progress: Callable[[float, float], None] | None = None,
    recorder_process: bool = False,
    transport_for: TransportFor | None = None,
    in_memory: bool = False,
) -> SimResult:
    """Run ``scenario`` for ``duration_s`` simulated seconds (default: the scenario's).

    Writes an MCAP recording to ``out`` if given, and returns what it recorded as
    :attr:`SimResult.recorded` (the :class:`~phalanx.recording.Recording` reading the file back
    gives, without reading it). ``recorder_process`` writes it from a process of its own, beside
    the loops (:class:`~phalanx.sim.recorder.ProcessRecorder`; the same file). ``progress(t,
    duration)`` is called about every simulated second. ``transport_for(role, robot)``: the
    transport each role is given (default: the bus itself; :func:`phalanx.build.build_lockstep`),
    seen through the scenario's network model if it has one. ``in_memory`` without ``out``: no
    file, but :attr:`SimResult.recorded` all the same (what a report needs).
    """
    duration = float(scenario.duration_s if duration_s is None else duration_s)
    timebase = SimTimebase()
    bus = InMemoryBus()
    given: TransportFor = transport_for or (lambda role, robot: bus)
    # every role's transport through the network model (if any); the recording hears what arrives
    network = NetworkedTransports(scenario.network, timebase, scenario.seed)

    def transports(role: str, robot: int | None) -> Transport:
        return given(role, robot) if role == "recorder" else network.wrap(given(role, robot))

    fleet = scenario.fleet
    recorder: InlineRecorder | ProcessRecorder | MemoryRecorder | None = None
    if out is not None:
        recorder = (ProcessRecorder if recorder_process else InlineRecorder)(Path(out), fleet, include_scans)
    elif in_memory:
        recorder = MemoryRecorder(fleet, include_scans)
    if recorder is not None:
        sink = RecordingSink(recorder, timebase, scenario.recording_epoch_s)
        every_kind = {use.kind: sink.receive for use in roles.RECORDER.reads}
        skip = () if include_scans else ("scan",)  # unrecorded scans are not decoded
        roles.subscribe(roles.RECORDER, transports("recorder", None), fleet, every_kind, skip=skip)
    recorded = None
    try:  # the recording process is ended whatever happens from here on
        built = build_lockstep(scenario, timebase, transports)
        world, server, agents = built.world.world, built.world, built.agents
        loops: list = [*network.loops, *built.loops]
        for agent in agents:  # what `phalanx agent` states at start-up, for the same comparison
            log.debug("sim agent %d %s", agent.robot, agent.clock_line())
        if progress is not None:
            loops.append(Progress(SimClock(timebase), duration, progress))
        run_loops(loops, timebase, until=duration)
        world.advance(duration)
        bus.publish(keys.truth(fleet), encode(world.truth()))
        bus.publish(keys.world_meta(fleet), encode(world.meta()))
        if progress is not None:
            progress(duration, duration)
    except BaseException:
        if recorder is not None:
            recorder.abort()  # the file is finished with what was recorded
        raise
    if recorder is not None:
        recorded = recorder.finish()
    return SimResult(
        duration_s=duration,
        ticks={a.robot: a.stats.ticks for a in agents},
        scans=server.stats.scans,
        dropped=server.dropped + sum(a.stats.dropped for a in agents),
        recording=Path(out) if out is not None else None,
        recorded=recorded,
        network=network_stats(network.loops),
    )
