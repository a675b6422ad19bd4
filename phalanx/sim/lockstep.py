"""The whole fleet in one process, lock-stepped on simulated world time.

The same :class:`~phalanx.world.model.World` and :class:`~phalanx.agents.agent.Agent` classes as
the distributed runtime, with the transport replaced by direct calls: each finished scan goes to
its own robot only, each command to the world, the operator's commands to each robot. Every
agent ticks on its own clock (offset, skew, jitter, phase) mapped to world time, so the run is
as asynchronous as the real one, and deterministic for a seed.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from phalanx.agents.agent import Agent
from phalanx.agents.clock import ClockModel, TickSchedule
from phalanx.operator.commands import OperatorModel, ScriptPlayer
from phalanx.scenario import Scenario, agent_config
from phalanx.wire import keys
from phalanx.world.model import World

# event kinds, in the order they are handled at equal times
_OPERATOR, _TRUTH, _TICK = 0, 1, 2


@dataclass
class SimResult:
    """What a lock-step run did: simulated duration [s], counts, and the recording path."""

    duration_s: float
    ticks: dict[int, int] = field(default_factory=dict)
    scans: int = 0
    recording: Path | None = None


class _Sink:
    """Where messages go: a recording (which decides whether it keeps scans), or nowhere."""

    def __init__(self, recorder, epoch_s: float = 0.0):
        self.recorder = recorder
        self.epoch_ns = int(round(epoch_s * 1e9))

    def write(self, key: str, msg, t: float) -> None:
        if self.recorder is not None:
            self.recorder.write(key, msg, self.epoch_ns + int(round(t * 1e9)))


def run_lockstep(
    scenario: Scenario,
    duration_s: float | None = None,
    out: Path | str | None = None,
    include_scans: bool = False,
    progress: Callable[[float, float], None] | None = None,
) -> SimResult:
    """Run ``scenario`` for ``duration_s`` simulated seconds (default: the scenario's).

    Writes an MCAP recording to ``out`` if given. ``progress(t, duration)`` is called about
    every simulated second.
    """
    duration = float(scenario.duration_s if duration_s is None else duration_s)
    seeds = np.random.SeedSequence(scenario.seed)
    world_seed, agents_seed = seeds.spawn(2)
    world = World(scenario, np.random.default_rng(world_seed))
    fleet = scenario.fleet
    ids = [r.id for r in scenario.robots]
    agents: dict[int, Agent] = {}
    clocks: dict[int, ClockModel] = {}
    schedules: dict[int, TickSchedule] = {}
    for rid, seq in zip(ids, agents_seed.spawn(len(ids))):
        cfg = agent_config(scenario, rid)
        agents[rid] = Agent(cfg)
        clocks[rid] = ClockModel.for_agent(cfg)
        schedules[rid] = TickSchedule.for_agent(cfg, start_s=clocks[rid].local(0.0), rng=np.random.default_rng(seq))
    operator = OperatorModel(scenario)
    player = ScriptPlayer(scenario.script)

    recorder = None
    if out is not None:
        from phalanx.recording import McapRecorder

        recorder = McapRecorder(Path(out), fleet, include_scans=include_scans, foxglove=True)
    sink = _Sink(recorder, scenario.recording_epoch_s)
    result = SimResult(duration_s=duration, ticks={rid: 0 for rid in ids}, recording=Path(out) if out else None)

    events: list[tuple[float, int, int]] = []
    for t in player.change_times():
        if t <= duration:
            heapq.heappush(events, (t, _OPERATOR, 0))
    truth_dt = 1.0 / scenario.world.truth_rate_hz
    heapq.heappush(events, (0.0, _TRUTH, 0))
    def next_tick(rid: int) -> float:
        t = clocks[rid].world(schedules[rid].next())
        while t < 0.0:  # a first tick jittered to before the start
            t = clocks[rid].world(schedules[rid].next())
        return t

    for rid in ids:
        heapq.heappush(events, (next_tick(rid), _TICK, rid))

    op_seq = 0
    next_progress = 0.0
    try:
        sink.write(keys.world_meta(fleet), world.meta(), 0.0)
        while events:
            t, kind, rid = heapq.heappop(events)
            if t > duration:
                break
            for scan in world.advance(t):
                result.scans += 1
                agent = agents[scan.robot]
                agent.note_received(keys.suffix("scan", scan.robot))
                agent.on_scan(scan, clocks[scan.robot].local(scan.stamp))
                sink.write(keys.scan(fleet, scan.robot), scan, scan.stamp)
            if kind == _OPERATOR:
                op_seq += 1
                for cmd in operator.commands(player.motion_at(t), op_seq):
                    agents[cmd.robot].note_received(keys.suffix("op", cmd.robot))
                    agents[cmd.robot].on_operator(cmd, clocks[cmd.robot].local(t))
                    sink.write(keys.op(fleet, cmd.robot), cmd, t)
            elif kind == _TRUTH:
                sink.write(keys.truth(fleet), world.truth(), t)
                heapq.heappush(events, (t + truth_dt, _TRUTH, 0))
            else:
                command, telemetry = agents[rid].tick(clocks[rid].local(t))
                world.apply_command(command)
                result.ticks[rid] += 1
                sink.write(keys.cmd(fleet, rid), command, t)
                sink.write(keys.telemetry(fleet, rid), telemetry, t)
                heapq.heappush(events, (next_tick(rid), _TICK, rid))
            if progress is not None and t >= next_progress:
                progress(t, duration)
                next_progress = t + 1.0
        world.advance(duration)
        sink.write(keys.truth(fleet), world.truth(), duration)
        sink.write(keys.world_meta(fleet), world.meta(), duration)
        if progress is not None:
            progress(duration, duration)
    finally:
        if recorder is not None:
            recorder.close()
    return result
