"""Every role of a run, declared once: its configuration, the keys it reads and writes, its restart.

A *role* is one job in a fleet: the router, the world, an agent, the operator's keeper, the
script player, the operator's verbs, the recorder, the view, the monitor, the replay. :data:`ROLES` is the table; what
the rest of Phalanx wires is derived from it, never written again:

- the router's access-control list (:func:`phalanx.runtime.session.user_rules`): a user may
  subscribe exactly what its roles read and put exactly what they write;
- every subscription a loop or a shell declares (the world's ``cmd/*``, agent K's ``scan/K``
  and ``op/K``, the keeper's ``op/*``, the view's and the recorder's kinds,
  ``RECORDER.read_exprs(fleet)``: every kind);
- the fleet plan's processes and their restart policy (:mod:`phalanx.runtime.plan`), so
  ``phalanx up``'s supervisor and the compose rendering restart what the table says.

``tests/test_roles.py`` fails when any of these disagrees with the table.

Keys are named by kind (``scan``, ``cmd``, ``op``, ``telemetry``, ``truth``, ``world/meta``,
``world/shape``) and, for a per-robot kind, whose: the role's *own* robot (``scan/K`` for agent
K) or *every* robot's (``scan/*``). The expressions themselves are built by
:mod:`phalanx.wire.keys` only.

Config types are named by their import path (a string, so this module imports nothing of the
layers it describes); the test resolves every name.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Literal

from phalanx.errors import InputError
from phalanx.wire import keys
from phalanx.wire.transport import Transport

Whose = Literal["own", "all"]


@dataclass(frozen=True)
class KeyUse:
    """A kind of key a role reads or writes: ``kind`` (:data:`phalanx.wire.keys.PER_ROBOT` or
    :data:`phalanx.wire.keys.FLEET_KINDS`) and, for a per-robot kind, whose (its own robot's or
    every robot's)."""

    kind: str
    whose: Whose | None = None

    def __post_init__(self) -> None:
        per_robot = self.kind in keys.PER_ROBOT
        if per_robot != (self.whose is not None) or not (per_robot or self.kind in keys.FLEET_KINDS):
            raise ValueError(
                f"key use {self.kind!r}/{self.whose!r}: a per-robot kind says whose, a fleet kind does not"
            )

    def expr(self, fleet: str, robot: int | None = None) -> str:
        """The key expression for ``fleet`` (``robot``: the role's own robot, for ``own``)."""
        if self.whose == "own":
            if robot is None:
                raise ValueError(f"{self.kind}/own needs the role's robot")
            return keys.of_kind(fleet, self.kind, robot)
        return keys.of_kind(fleet, self.kind, "*" if self.whose == "all" else None)

    def kind_expr(self, fleet: str) -> str:
        """The kind-level expression (every robot's, for a per-robot kind): what a publisher is
        told about subscriptions on (a declaration on ``cmd/*`` does not match a rule on ``cmd/3``)."""
        return keys.of_kind(fleet, self.kind, None if self.whose is None else "*")


def own(kind: str) -> KeyUse:
    return KeyUse(kind, "own")


def every(kind: str) -> KeyUse:
    return KeyUse(kind, "all")


def fleet_key(kind: str) -> KeyUse:
    return KeyUse(kind)


@dataclass(frozen=True)
class RestartPolicy:
    """When and how often a role's process is restarted after it dies on its own.

    The ``k``-th quick restart in a row waits ``min(initial_backoff_s * factor**(k-1),
    max_backoff_s)`` [s]; a child that ran ``healthy_after_s`` [s] before dying starts again
    from ``initial_backoff_s``. More than ``max_restarts`` restarts within ``window_s`` [s]:
    give up on it (the run ends unhealthy).
    """

    restart: bool = True
    initial_backoff_s: float = 0.5
    factor: float = 2.0
    max_backoff_s: float = 8.0
    healthy_after_s: float = 10.0
    max_restarts: int = 5
    window_s: float = 60.0

    def backoff(self, quick_deaths: int) -> float:
        """The wait [s] before a restart after ``quick_deaths`` quick deaths in a row (0: the first)."""
        return min(self.initial_backoff_s * self.factor ** max(quick_deaths, 0), self.max_backoff_s)


NO_RESTART = RestartPolicy(restart=False)

AGENT_USER = "agent-{robot}"
"""The Zenoh username of robot K's agent (``agent-3``); the other roles' users are fixed names."""


@dataclass(frozen=True)
class Role:
    """One role of a run.

    ``config``: the import path of the type it is built from. ``user``: the Zenoh username its
    session logs in with (:data:`AGENT_USER` for agents; None for the router, which
    authenticates the others). ``process``: the name of the plan's process that hosts it (None:
    not part of a fleet's plan, started by a person). ``watches_sessions``: it may follow every
    session's liveliness token (who is logged in).
    """

    name: str
    summary: str
    config: str
    user: str | None
    process: str | None
    reads: tuple[KeyUse, ...] = ()
    writes: tuple[KeyUse, ...] = ()
    restart: RestartPolicy = NO_RESTART
    watches_sessions: bool = False

    @property
    def per_robot(self) -> bool:
        """Whether there is one of this role per robot (its keys name its own robot)."""
        return self.user == AGENT_USER

    def user_name(self, robot: int | None = None) -> str | None:
        """Its Zenoh username (agent K's for ``robot`` K)."""
        if self.user == AGENT_USER:
            if robot is None:
                raise ValueError(f"role {self.name} is per robot: give the robot")
            return AGENT_USER.format(robot=robot)
        return self.user

    def read_exprs(self, fleet: str, robot: int | None = None) -> list[str]:
        """The key expressions it subscribes, one per kind, in the table's order."""
        return [k.expr(fleet, robot) for k in self.reads]

    def write_exprs(self, fleet: str, robot: int | None = None) -> list[str]:
        """The key expressions it publishes on."""
        return [k.expr(fleet, robot) for k in self.writes]

    def reads_kind(self, kind: str) -> bool:
        return any(k.kind == kind for k in self.reads)


ROUTER = Role(
    "router",
    "the Zenoh router: authenticates every session and enforces the access-control list derived from the role table",
    config="phalanx.runtime.session.RunDir",
    user=None,
    process="router",
    # every client waits for the router: bring it back at once, and keep trying
    restart=RestartPolicy(initial_backoff_s=0.1, max_backoff_s=2.0, max_restarts=10),
)
WORLD = Role(
    "world",
    "the world loop: integrates the robots' commands, ray-casts each robot's scan, publishes truth",
    config="phalanx.scenario.schema.Scenario",
    user="world",
    process="world",
    reads=(every("cmd"),),
    writes=(every("scan"), fleet_key("truth"), fleet_key("world/meta"), fleet_key("world/shape")),
    # the physics stands still while the world is down: back soon (from its snapshot)
    restart=RestartPolicy(initial_backoff_s=0.2),
)
AGENT = Role(
    "agent",
    "robot K's loop on its own clock: its scan and its operator command in, its velocity command and telemetry out",
    config="phalanx.scenario.agent_config.AgentConfig",
    user=AGENT_USER,
    process="agent",
    reads=(own("scan"), own("op")),
    writes=(own("cmd"), own("telemetry")),
    restart=RestartPolicy(initial_backoff_s=0.5),
)
KEEPER = Role(
    "keeper",
    "the operator's keeper: holds every robot's command in force and republishes it (late joiners, leases)",
    config="phalanx.scenario.schema.Scenario",
    user="operator",
    process="operator",
    reads=(every("op"),),
    writes=(every("op"),),
    restart=RestartPolicy(initial_backoff_s=0.2),  # resumes from its state file
)
PLAYER = Role(
    "player",
    "the scenario's [[script]] on world time (its 0 s is the world's), sent through the keeper's link",
    config="phalanx.scenario.schema.Scenario",
    user="operator",
    process="operator",  # hosted by the keeper's process, restarted with it; resumes where it was
    reads=(fleet_key("world/shape"),),  # world time: the script's 0 s is the world's
    writes=(every("op"),),
    restart=RestartPolicy(initial_backoff_s=0.2),
)
OPERATOR = Role(
    "operator",
    "the operator's verbs, teleop and the cockpit's joystick: learn the fleet, send commands, confirm them",
    config="phalanx.operator.commands.OperatorModel",
    user="operator",
    process=None,  # a person's command, never restarted
    reads=(every("op"), every("telemetry"), fleet_key("world/shape")),
    writes=(every("op"),),
    watches_sessions=True,  # `operator status` names duplicate and unidentified sessions
)
RECORDER = Role(
    "recorder",
    "the recorder: every key of the fleet into MCAP; up's status listens as this user too",
    config="phalanx.runtime.session.Credentials",
    user="recorder",
    process="recorder",
    # every kind, one expression per kind, not ``phalanx/<fleet>/**``: a declared publisher is
    # told only of subscriptions its ACL ``matching`` rule includes, and a ``**`` subscription is
    # included by none, so it would get only each publisher's first sample (measured)
    reads=(*(every(k) for k in keys.PER_ROBOT), *(fleet_key(k) for k in keys.FLEET_KINDS)),
    restart=RestartPolicy(initial_backoff_s=0.2),  # writes the next segment
    watches_sessions=True,
)
VIEW = Role(
    "view",
    "the cockpit: what the robots report and the truth, drawn in a browser (its joystick is the operator's)",
    config="phalanx.runtime.session.Credentials",
    user="view",
    process="view",  # `up --view` only
    reads=(fleet_key("world/meta"), fleet_key("truth"), every("telemetry"), every("scan")),
)

MONITOR = Role(
    "monitor",
    "a person's read-only look at a running fleet (`phalanx topic`): what the robots report and the operator sends",
    config="phalanx.runtime.session.Credentials",
    user="monitor",
    process=None,  # a person's command, never restarted
    reads=(every("telemetry"), every("op"), fleet_key("world/shape")),  # never truth, world/meta or scans
)

REPLAY = Role(
    "replay",
    "`phalanx play`: a recording's truth, scans and commands put back on a live router as recorded",
    config="phalanx.runtime.session.Credentials",
    user="replay",
    process=None,  # a person's command, never restarted
    # what the world, the agents and the operator wrote; never telemetry (a re-run agent's own)
    writes=(
        every("scan"),
        every("cmd"),
        every("op"),
        fleet_key("truth"),
        fleet_key("world/meta"),
        fleet_key("world/shape"),
    ),
)

ROLES: dict[str, Role] = {
    r.name: r for r in (ROUTER, WORLD, AGENT, KEEPER, PLAYER, OPERATOR, RECORDER, VIEW, MONITOR, REPLAY)
}
"""The table, in start order (the router first)."""

FIXED_USERS: tuple[str, ...] = tuple(dict.fromkeys(r.user for r in ROLES.values() if r.user and r.user != AGENT_USER))
"""The usernames that are not per robot: ``world``, ``operator``, ``recorder``, ``view``, ``monitor``, ``replay``."""


def role(name: str) -> Role:
    """The role called ``name``, or an :class:`InputError` listing the roles."""
    try:
        return ROLES[name]
    except KeyError:
        raise InputError(f"role {name!r} is not a Phalanx role; roles are {', '.join(ROLES)}") from None


def roles_of_user(user: str) -> list[Role]:
    """The roles that log in as ``user`` (``agent-3``: the agent role)."""
    if user.startswith("agent-") and user[6:].isdigit():
        return [AGENT]
    return [r for r in ROLES.values() if r.user == user]


def process_policy(process: str) -> RestartPolicy:
    """The restart policy of a plan's process: that of the roles it hosts (they agree; a test
    checks), :data:`NO_RESTART` for a process no role restarts."""
    hosted = [r for r in ROLES.values() if r.process == process]
    return hosted[0].restart if hosted else NO_RESTART


@dataclass(frozen=True)
class UserKeys:
    """What one Zenoh user may do, the union over its roles in the table's order: subscribe
    ``reads``, put on ``writes``, and be told of subscriptions on ``matching`` (the kinds it writes)."""

    reads: list[str]
    writes: list[str]
    matching: list[str]


def user_keys(fleet: str, user: str, robot: int | None = None) -> UserKeys:
    """:class:`UserKeys` of ``user`` (``robot``: agent K's id)."""
    reads: dict[str, None] = {}
    writes: dict[str, None] = {}
    matching: dict[str, None] = {}
    for r in roles_of_user(user):
        reads.update(dict.fromkeys(r.read_exprs(fleet, robot)))
        writes.update(dict.fromkeys(r.write_exprs(fleet, robot)))
        matching.update(dict.fromkeys(k.kind_expr(fleet) for k in r.writes))
    return UserKeys(list(reads), list(writes), list(matching))


def subscribe(
    role: Role,
    transport: Transport,
    fleet: str,
    handlers: Mapping[str, Callable[[str, bytes], None]],
    *,
    robot: int | None = None,
    elsewhere: Collection[str] = (),
    skip: Collection[str] = (),
) -> list[str]:
    """Subscribe every key ``role`` reads, each with ``handlers[kind]``; returns the expressions.

    ``elsewhere``: kinds the role reads through another object of the same process (the
    operator's ``op/*`` is the keeper's); ``skip``: kinds the user turned off (the view's scans).
    A kind the table names with no handler is a bug in the loop, and raises at construction.
    """
    out = []
    for use in role.reads:
        if use.kind in elsewhere or use.kind in skip:
            continue
        if use.kind not in handlers:
            raise ValueError(f"role {role.name} reads {use.kind} (phalanx.roles) but its loop has no handler for it")
        expr = use.expr(fleet, robot)
        transport.subscribe(expr, handlers[use.kind])
        out.append(expr)
    return out
