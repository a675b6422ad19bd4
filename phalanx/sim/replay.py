"""A recording played back onto a transport, and one robot re-run against its recorded inputs.

:func:`load_samples` reads a recording's messages as wire samples (MessagePack, as the world,
the agents and the keeper published them), each at its world time [s] (log time mapped onto the
world clock: :func:`phalanx.recording.builder.time_origin_ns`). :class:`RecordingPlayer` is a
loop (:mod:`phalanx.loop`) that publishes each sample when its clock reaches ``start + t / rate``;
``phalanx play`` (:mod:`phalanx.runtime.play`) hosts it over Zenoh on the wall clock, and
:func:`rerun_agent` on the in-memory bus and simulated time.

What is played is what the replay role writes (:data:`phalanx.roles.REPLAY`): every scan, every
velocity and operator command, truth, ``world/meta`` and ``world/shape``; with ``robot`` K only
robot K's inputs (``scan/K``, ``op/K``) and the fleet's ``world/meta`` and ``world/shape``, so
agent K can run live against them.

**Equal commands.** Agent K's commands are a function of its configuration and seed (its clock
offset, skew, tick phase and jitter draws, its dither), its inputs, and *when* each input
arrived on its own clock. :func:`rerun_agent` rebuilds agent K with the one builder
(:func:`phalanx.build.build_agent`) on its own clock over a simulated timebase that starts, as in
``phalanx sim``, at world time 0, and delivers its recorded scans and operator commands at their
recorded world times. For a recording made by ``phalanx sim`` (with ``--scans``) and no
``[network]`` model on the way to the robot, every tick then sees the same latest scan at the
same clock reading as in the recording, and the commands come out equal: the same count, the
same ``seq`` and ``stamp``, ``vx``/``vy`` within :data:`EQUAL_M_S` (a recording keeps log times
to the nanosecond, so an arrival time moves by less than 1 ns, and that is all that differs).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from phalanx import roles
from phalanx.build import agent_clock, build_agent
from phalanx.clock import Clock, SimTimebase
from phalanx.errors import InputError
from phalanx.loop import run_loops
from phalanx.network.model import with_network
from phalanx.recording.builder import time_origin_ns
from phalanx.recording.segment_io import stream_messages
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.schema import Scenario, scenario_from_json
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Message, Truth, VelocityCommand, WorldMeta

EQUAL_M_S = 1e-9
"""Two velocity commands are equal when their ``vx`` and ``vy`` differ by at most this [m/s]."""

AGENT_INPUTS = ("scan", "op")
"""The per-robot kinds an agent reads (``--robot K`` plays robot K's of these)."""

ROUNDING_S = 1e-6
"""A margin [s] on a recorded log time (kept to the nanosecond) when a re-run stops at it."""

FLEET_CONTEXT = ("world/meta", "world/shape")
"""The fleet kinds played beside one robot's inputs."""


@dataclass(frozen=True)
class Sample:
    """One recorded message as it goes on the wire: ``key``, ``at_s`` [s; world clock], ``payload``."""

    key: str
    at_s: float
    payload: bytes


@dataclass
class Played:
    """A recording read for playing: its fleet, its scenario (from ``world/meta``), the samples to
    play in world-time order, and robot K's recorded velocity commands (with ``robot``)."""

    fleet: str
    scenario: Scenario | None
    samples: list[Sample]
    commands: list[tuple[float, VelocityCommand]] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        """World time [s] from the first sample to the last (0 with fewer than two)."""
        return self.samples[-1].at_s - self.samples[0].at_s if len(self.samples) > 1 else 0.0


def played_kinds(robot: int | None) -> set[str]:
    """The key kinds a replay plays: the replay role's writes, or with ``robot`` one agent's inputs."""
    if robot is None:
        return {use.kind for use in roles.REPLAY.writes}
    return {*AGENT_INPUTS, *FLEET_CONTEXT}


def _wanted(kind: str, key_robot: int | None, robot: int | None, kinds: set[str]) -> bool:
    return kind in kinds and (robot is None or key_robot is None or key_robot == robot)


def load_samples(path: str | Path, robot: int | None = None) -> Played:  # noqa: C901 - one pass: keep what is played, the origin's truth and robot K's commands
    """The samples of recording ``path`` to play (``robot``: robot K's inputs only), with an
    :class:`InputError` for a recording with nothing to play or, with ``robot``, no scans of K."""
    kinds = played_kinds(robot)
    kept: list[tuple[str, int, Message]] = []
    commands: list[tuple[int, VelocityCommand]] = []
    truth_ns: list[int] = []
    truth_t: list[float] = []
    meta: WorldMeta | None = None
    fleet = ""
    for m in stream_messages(path, include_scans=True):
        try:
            fleet, kind, key_robot = keys.parse(m.topic)
        except ValueError:
            continue
        msg = m.message
        if isinstance(msg, Truth):
            truth_ns.append(m.log_time_ns)
            truth_t.append(msg.stamp)
        elif isinstance(msg, WorldMeta):
            meta = msg
        if robot is not None and kind == "cmd" and key_robot == robot and isinstance(msg, VelocityCommand):
            commands.append((m.log_time_ns, msg))
        if _wanted(kind, key_robot, robot, kinds):
            kept.append((m.topic, m.log_time_ns, msg))  # type: ignore[arg-type]  # stream_messages decodes Phalanx messages only
    if not kept:
        raise InputError(f"recording {path} has no messages to play; check the file (`phalanx info {path}`)")
    if robot is not None and not any(keys.parse(k)[1] == "scan" for k, _, _ in kept):
        raise InputError(
            f"--robot {robot}: recording {path} holds no scans of robot {robot}; "
            "record them with `phalanx sim --scans` (or pick a robot of the fleet)"
        )
    origin = time_origin_ns(truth_ns, truth_t, min(ns for _, ns, _ in kept))
    kept.sort(key=lambda item: item[1])
    samples = [Sample(key, (ns - origin) / 1e9, encode(msg)) for key, ns, msg in kept]
    scenario = scenario_from_json(meta.scenario_json) if meta is not None else None
    return Played(fleet, scenario, samples, [((ns - origin) / 1e9, c) for ns, c in commands])


class RecordingPlayer:
    """A loop that publishes ``samples`` on ``transport``: sample ``s`` when ``clock`` reads
    ``start_s + (s.at_s - first_s) / rate`` [s; ``clock``] (``first_s``: the first sample's time,
    or ``origin_s`` if given: world time ``origin_s`` plays at ``start_s``). ``on_sample(sample)``
    is called after each publication. Finished (``next_wake() == inf``) after the last."""

    priority = 0  # inputs first among loops due at one instant, as the world's are
    reactive = False

    def __init__(
        self,
        samples: list[Sample],
        transport,
        clock: Clock,
        *,
        rate: float = 1.0,
        start_s: float | None = None,
        origin_s: float | None = None,
        on_sample: Callable[[Sample], None] | None = None,
    ):
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"--rate {rate!r}: the replay rate must be a positive number (1 = real time, 10 = 10x)")
        self.samples = samples
        self.transport = transport
        self.clock = clock
        self.rate = float(rate)
        self.start_s = clock.now() if start_s is None else float(start_s)
        self.origin_s = (samples[0].at_s if samples else 0.0) if origin_s is None else float(origin_s)
        self.on_sample = on_sample
        self.published = 0

    def _due_at(self, sample: Sample) -> float:
        return self.start_s + (sample.at_s - self.origin_s) / self.rate

    def next_wake(self) -> float:
        if self.published >= len(self.samples):
            return math.inf
        return self._due_at(self.samples[self.published])

    def wake(self) -> None:
        now = self.clock.now()
        while self.published < len(self.samples) and self._due_at(self.samples[self.published]) <= now:
            sample = self.samples[self.published]
            self.transport.publish(sample.key, sample.payload)
            self.published += 1
            if self.on_sample is not None:
                self.on_sample(sample)

    @property
    def done(self) -> bool:
        return self.published >= len(self.samples)


@dataclass(frozen=True)
class CommandMatch:
    """Robot K's commands re-run against the recorded ones: how many of each, how many equal
    (:func:`commands_equal`), and the largest difference in ``vx``/``vy`` [m/s] over the pairs."""

    robot: int
    recorded: int
    rerun: int
    equal: int
    max_diff_m_s: float

    @property
    def all_equal(self) -> bool:
        return self.recorded == self.rerun == self.equal and self.recorded > 0


def commands_equal(a: VelocityCommand, b: VelocityCommand, tol_m_s: float = EQUAL_M_S) -> bool:
    """The same command: robot, ``seq`` and ``stamp`` exactly, ``vx``/``vy`` within ``tol_m_s``."""
    return (
        a.robot == b.robot
        and a.seq == b.seq
        and a.stamp == b.stamp
        and abs(a.vx - b.vx) <= tol_m_s
        and abs(a.vy - b.vy) <= tol_m_s
    )


def compare_commands(
    robot: int, recorded: Iterable[VelocityCommand], rerun: Iterable[VelocityCommand], tol_m_s: float = EQUAL_M_S
) -> CommandMatch:
    """Pair the commands by ``seq`` and count the equal ones."""
    by_seq = {c.seq: c for c in recorded}
    mine = list(rerun)
    equal, worst = 0, 0.0
    for c in mine:
        r = by_seq.get(c.seq)
        if r is None:
            continue
        worst = max(worst, abs(c.vx - r.vx), abs(c.vy - r.vy))
        equal += commands_equal(r, c, tol_m_s)
    return CommandMatch(robot, len(by_seq), len(mine), equal, worst)


def rerun_agent(played: Played, robot: int, until_s: float | None = None) -> tuple[CommandMatch, list[VelocityCommand]]:
    """Re-run robot ``robot``'s agent in lock step against the recorded inputs in ``played``
    (:func:`load_samples` with that robot) up to world time ``until_s`` (default: its last
    recorded command); its commands and how they compare with the recorded ones."""
    if played.scenario is None:
        raise InputError("the recording has no world/meta (its scenario); a re-run needs the robot's configuration")
    if robot not in {r.id for r in played.scenario.robots}:
        ids = ", ".join(str(r.id) for r in played.scenario.robots)
        raise InputError(f"--robot {robot}: not a robot of this recording's fleet (robots {ids})")
    config = agent_config(played.scenario, robot)
    timebase = SimTimebase()
    bus = InMemoryBus()
    rerun: list[VelocityCommand] = []
    decoder = decoder_for_kind("cmd", played.fleet)

    def heard(key: str, payload: bytes) -> None:
        msg = decoder.decode(key, payload)
        if isinstance(msg, VelocityCommand):
            rerun.append(msg)

    bus.subscribe(keys.cmd(played.fleet, robot), heard)
    # the agent's transport as `phalanx sim` and `phalanx agent` give it (through its network model)
    transport, network = with_network(bus, config.network, timebase, config.seed)
    agent = build_agent(config, transport, agent_clock(config, timebase))
    inputs = [s for s in played.samples if keys.parse(s.key)[1] in AGENT_INPUTS]
    player = RecordingPlayer(inputs, bus, Clock(timebase), start_s=0.0, origin_s=0.0)
    end = until_s if until_s is not None else (played.commands[-1][0] if played.commands else played.span_s)
    end += ROUNDING_S  # the last recorded command's log time is rounded to the nanosecond
    run_loops([*network, player, agent], timebase, until=end)
    recorded = [c for t, c in played.commands if t <= end]
    return compare_commands(robot, recorded, rerun), rerun
