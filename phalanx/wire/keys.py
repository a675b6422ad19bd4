"""Every Zenoh key expression Phalanx uses is built here, and nowhere else.

``phalanx/<fleet>/scan/<id>``, ``cmd/<id>``, ``op/<id>``, ``telemetry/<id>``, ``truth``,
``world/meta``, ``world/shape``. Recordings use the same strings as MCAP topics.
"""

from __future__ import annotations

import functools
import re

from phalanx.errors import InputError

ROOT = "phalanx"
PER_ROBOT = ("scan", "cmd", "op", "telemetry")
_FLEET = re.compile(r"^[A-Za-z0-9_-]+$")


def check_fleet(fleet: str) -> str:
    if not _FLEET.match(fleet):
        raise InputError(f"fleet name {fleet!r} may use only letters, digits, '-' and '_'")
    return fleet


def robot_key(fleet: str, kind: str, robot: int | str) -> str:
    """``phalanx/<fleet>/<kind>/<robot>``; ``robot`` may be ``"*"`` for a wildcard subscription."""
    if kind not in PER_ROBOT:
        raise ValueError(f"unknown per-robot key kind {kind!r}")
    return f"{ROOT}/{check_fleet(fleet)}/{kind}/{robot}"


def scan(fleet: str, robot: int | str) -> str:
    return robot_key(fleet, "scan", robot)


def cmd(fleet: str, robot: int | str) -> str:
    return robot_key(fleet, "cmd", robot)


def op(fleet: str, robot: int | str) -> str:
    return robot_key(fleet, "op", robot)


def telemetry(fleet: str, robot: int | str) -> str:
    return robot_key(fleet, "telemetry", robot)


def truth(fleet: str) -> str:
    return f"{ROOT}/{check_fleet(fleet)}/truth"


def world_meta(fleet: str) -> str:
    return f"{ROOT}/{check_fleet(fleet)}/world/meta"


def world_shape(fleet: str) -> str:
    """The fleet's desired shape and limits without truth (:class:`FleetShape`): the operator's."""
    return f"{ROOT}/{check_fleet(fleet)}/world/shape"


UNIDENTIFIED = "unidentified"
"""The name under ``alive/`` that the router announces a session by when no bound session id
or token of its own names it (no user has this name, so no client may declare it)."""


def alive(fleet: str, user: str, session: str = "*") -> str:
    """``phalanx/<fleet>/alive/<user>/<session zid>``: the liveliness token of one session of
    ``user`` (``"*"`` in either place for a liveliness subscription). Not a data key."""
    if "/" in user or "/" in session:
        raise ValueError(f"user {user!r} and session {session!r} must not contain '/'")
    return f"{ROOT}/{check_fleet(fleet)}/alive/{user}/{session}"


def parse_alive(key: str) -> tuple[str, str, str]:
    """``(fleet, user, session zid)`` of an :func:`alive` key; ``ValueError`` for any other key."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "alive":
        raise ValueError(f"not a Phalanx liveliness key: {key!r}")
    return parts[1], parts[3], parts[4]


FLEET_KINDS = ("truth", "world/meta", "world/shape")
"""The kinds of key a fleet has once (not per robot)."""


def of_kind(fleet: str, kind: str, robot: int | str | None = None) -> str:
    """The key of ``kind`` (one of :data:`PER_ROBOT` or :data:`FLEET_KINDS`): robot ``robot``'s
    (``"*"`` for every robot's) for a per-robot kind, the fleet's for the others."""
    if kind in PER_ROBOT:
        if robot is None:
            raise ValueError(f"a {kind} key names a robot (or '*')")
        return robot_key(fleet, kind, robot)
    if kind not in FLEET_KINDS:
        raise ValueError(f"unknown key kind {kind!r}")
    return f"{ROOT}/{check_fleet(fleet)}/{kind}"


def includes(key_expr: str, key: str) -> bool:
    """Whether ``key_expr`` matches every key ``key`` matches (``*``: one chunk, ``**``: any number)."""

    def match(e: list[str], k: list[str]) -> bool:
        if not e:
            return not k
        if e[0] == "**":
            return any(match(e[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (e[0] == "*" or e[0] == k[0]) and k[0] != "**" and match(e[1:], k[1:])

    return match(str(key_expr).split("/"), str(key).split("/"))


def everything(fleet: str) -> str:
    return f"{ROOT}/{check_fleet(fleet)}/**"


@functools.lru_cache(maxsize=4096)
def parse(key: str) -> tuple[str, str, int | None]:
    """``(fleet, kind, robot)`` of a key; kind is one of PER_ROBOT, ``truth``, ``world/meta`` or ``world/shape``.

    Raises ``ValueError`` for a key outside the key space. Results are cached (a process sees a
    handful of keys, millions of times).
    """
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"not a Phalanx key: {key!r}")
    fleet = parts[1]
    rest = parts[2:]
    if len(rest) == 2 and rest[0] in PER_ROBOT and rest[1].isdigit():
        return fleet, rest[0], int(rest[1])
    if rest == ["truth"]:
        return fleet, "truth", None
    if rest == ["world", "meta"]:
        return fleet, "world/meta", None
    if rest == ["world", "shape"]:
        return fleet, "world/shape", None
    raise ValueError(f"not a Phalanx key: {key!r}")


def suffix(kind: str, robot: int | None) -> str:
    """Short form used in telemetry counters: ``scan/3``, ``truth``."""
    return kind if robot is None else f"{kind}/{robot}"
