"""One builder: every role's loop from its configuration, a transport, a clock and a seed.

``phalanx sim`` (:mod:`phalanx.sim.lockstep`), the process shells (``phalanx world``, ``agent``,
``operator serve``: :mod:`phalanx.runtime`) and every test harness build their loops here and
nowhere else, so the two run modes cannot drift apart in how a role is made:

- :func:`build_world`: the world loop from the resolved scenario (its noise from
  :func:`phalanx.seeding.world_noise` of the seed; :func:`world_model` resumes from a snapshot);
- :func:`build_agent`: robot K's loop from its :class:`~phalanx.scenario.AgentConfig` alone
  (its tick jitter and pulse dither from its own seed, :mod:`phalanx.seeding`);
- :func:`build_keeper`: the operator's keeper (the command in force, republished);
- :func:`build_player`: the scenario's script on world time (its 0 s is world time 0);
  :func:`build_file_player`: a script file played from now (``phalanx operator play``);
- :func:`build_lockstep`: all of them for one simulated timebase, each given the transport that
  ``transport_for(role, robot)`` returns: the one place where a run's transports are chosen, so a
  network model (delay, loss) wraps every role's transport here.

:func:`build` dispatches by role name (:data:`phalanx.roles.ROLES`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phalanx import roles, seeding
from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.agents.ports import AgentPort
from phalanx.agents.process import AgentProcess
from phalanx.clock import Clock, SimClock, SimTimebase
from phalanx.loop import Loop
from phalanx.operator.commands import OperatorModel
from phalanx.operator.keeper import CommandKeeper, OperatorLink, ScriptPlayer
from phalanx.scenario.agent_config import AgentConfig, agent_config
from phalanx.scenario.schema import Scenario, ScriptStep
from phalanx.wire.transport import Transport
from phalanx.world.loop import WorldServer
from phalanx.world.model import World

KEEPER_PERIOD_S = 0.5
"""The operator keeper republishes the command in force this often [s], in both modes."""

TransportFor = Callable[[str, "int | None"], Transport]
"""``transport_for(role name, robot id or None)``: the transport a role is given."""


def world_model(scenario: Scenario, seed: int | None = None, resume: dict[str, Any] | None = None) -> World:
    """The world's state (no loop yet) of ``scenario`` (``seed``: the scenario's by default).

    ``resume``: a snapshot (:meth:`World.snapshot`) to start from instead of the scenario's start;
    its noise then comes from the resumed stream (:func:`phalanx.seeding.world_noise`). Raises
    ``KeyError``/``ValueError`` for a snapshot that does not fit the fleet.
    """
    seed = scenario.seed if seed is None else seed
    if resume is None:
        return World(scenario, seeding.world_noise(seed))
    world = World(scenario, seeding.world_noise(seed, resumed_at_s=float(resume.get("time", 0.0))))
    world.restore(resume)
    return world


def build_world(
    scenario: Scenario,
    transport: Transport,
    clock: Clock,
    seed: int | None = None,
    *,
    world: World | None = None,
    snapshot_path: Path | None = None,
) -> WorldServer:
    """The world loop of ``scenario`` (``seed``: the scenario's by default) on ``world``
    (default: :func:`world_model` at the scenario's start); ``snapshot_path``: write its
    snapshot there every second."""
    return WorldServer(
        world_model(scenario, seed) if world is None else world,
        transport,
        clock,
        physics_rate_hz=scenario.world.physics_rate_hz,
        truth_rate_hz=scenario.world.truth_rate_hz,
        snapshot_path=snapshot_path,
    )


def build_agent(
    config: AgentConfig, transport: Transport, clock: Clock, seed: int | None = None, *, port: AgentPort | None = None
) -> AgentProcess:
    """Robot ``config.robot``'s loop on ``clock`` (its own clock: offset and skew applied by the
    caller's :class:`~phalanx.clock.Clock`). ``seed``: the robot's own (``config.seed`` by default).
    ``port``: where its scans come from and its velocity goes (:mod:`phalanx.agents.ports`; by
    default the Phalanx world's ``scan/K`` and ``cmd/K`` on ``transport``)."""
    seed = config.seed if seed is None else seed
    schedule = TickSchedule.for_agent(config, start_s=clock.now(), rng=seeding.agent_ticks(seed))
    return AgentProcess(Agent(config, rng=seeding.agent_dither(seed)), transport, clock, schedule, port=port)


def agent_clock(config: AgentConfig, timebase: SimTimebase) -> SimClock:
    """Robot ``config.robot``'s own clock on a simulated timebase (its offset and skew)."""
    return SimClock(timebase, config.clock_offset_s, config.clock_skew)


def build_keeper(
    model: OperatorModel | Scenario,
    transport: Transport,
    clock: Clock,
    seed: int | None = None,
    *,
    period_s: float | None = KEEPER_PERIOD_S,
    listen_s: float = 0.0,
    seq_clock: Callable[[], int] | None = None,
) -> CommandKeeper:
    """The operator's keeper for a fleet (``period_s`` None: a keeper that only listens, as the
    one-shot verbs use). It draws no random numbers; ``seed`` is accepted for the one signature."""
    del seed
    if isinstance(model, Scenario):
        model = OperatorModel(model)
    kwargs: dict[str, Any] = {} if seq_clock is None else {"seq_clock": seq_clock}
    return CommandKeeper(model, transport, clock, period_s=period_s, listen_s=listen_s, **kwargs)


def build_player(
    scenario: Scenario, keeper: CommandKeeper, transport: Transport, clock: Clock, *, resume: bool = False
) -> ScriptPlayer:
    """The scenario's ``[[script]]`` on world time, sent through ``keeper``'s link (``resume``: a
    restarted keeper's player, which skips the changes the world's time has passed)."""
    return ScriptPlayer(keeper.link, scenario.script, clock, world=transport, resume=resume)


def build_file_player(
    link: OperatorLink, steps: list[ScriptStep], clock: Clock, *, start_after_s: float = 0.0
) -> ScriptPlayer:
    """A script from a file (``phalanx operator play FILE``): its 0 s is ``start_after_s`` [s]
    after now on ``clock``, not world time (a person plays it into a running fleet)."""
    return ScriptPlayer(link, steps, clock, start_after_s=start_after_s)


def build(role: str, config: Any, transport: Transport, clock: Clock, seed: int | None = None, **options: Any) -> Loop:
    """The loop of role ``role`` (a name of :data:`phalanx.roles.ROLES` that has a loop: world,
    agent, keeper) from its configuration, a transport, a clock and a seed."""
    builders: dict[str, Callable[..., Loop]] = {"world": build_world, "agent": build_agent, "keeper": build_keeper}
    if role not in builders:
        roles.role(role)  # an unknown name says which roles there are
        raise ValueError(f"role {role!r} has no loop of its own to build (loops: {', '.join(builders)})")
    return builders[role](config, transport, clock, seed, **options)


@dataclass
class LockstepFleet:
    """Every loop of a run on one simulated timebase, as :func:`build_lockstep` made them."""

    scenario: Scenario
    timebase: SimTimebase
    world: WorldServer
    keeper: CommandKeeper
    player: ScriptPlayer
    agents: list[AgentProcess] = field(default_factory=list)

    @property
    def loops(self) -> list[Loop]:
        """The loops in the order ``phalanx sim`` runs them (ties broken by this order)."""
        return [self.world, self.keeper, self.player, *self.agents]


def build_lockstep(scenario: Scenario, timebase: SimTimebase, transport_for: TransportFor) -> LockstepFleet:
    """The whole fleet of ``scenario`` on ``timebase``: the world, the keeper, the script player
    and one agent per robot, each on its own clock, each given ``transport_for(role, robot)``."""

    def seq_clock() -> int:
        return int(timebase.now() * 1000)

    world = build_world(scenario, transport_for("world", None), SimClock(timebase))
    keeper_transport = transport_for("keeper", None)
    keeper = build_keeper(scenario, keeper_transport, SimClock(timebase), seq_clock=seq_clock)
    player = build_player(scenario, keeper, transport_for("player", None), SimClock(timebase))
    agents = []
    for robot in (r.id for r in scenario.robots):
        config = agent_config(scenario, robot)
        agents.append(build_agent(config, transport_for("agent", robot), agent_clock(config, timebase)))
    return LockstepFleet(scenario, timebase, world, keeper, player, agents)
