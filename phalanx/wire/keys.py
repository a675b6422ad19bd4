"""Every Zenoh key expression Phalanx uses is built here, and nowhere else.

``phalanx/<fleet>/scan/<id>``, ``cmd/<id>``, ``op/<id>``, ``telemetry/<id>``, ``truth``,
``world/meta``. Recordings use the same strings as MCAP topics.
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


def everything(fleet: str) -> str:
    return f"{ROOT}/{check_fleet(fleet)}/**"


def record_key_exprs(fleet: str) -> list[str]:
    """The key expressions that cover a fleet's traffic, one per kind: subscribe these (not
    ``phalanx/<fleet>/**``) to see everything.

    A declared publisher is only told about subscriptions its ACL ``matching`` rule includes;
    a ``**`` subscription is included by none, so it would get only each publisher's first
    sample (measured).
    """
    f = check_fleet(fleet)
    return [*(robot_key(f, kind, "*") for kind in PER_ROBOT), truth(f), world_meta(f)]


@functools.lru_cache(maxsize=4096)
def parse(key: str) -> tuple[str, str, int | None]:
    """``(fleet, kind, robot)`` of a key; kind is one of PER_ROBOT, ``truth`` or ``world/meta``.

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
    raise ValueError(f"not a Phalanx key: {key!r}")


def suffix(kind: str, robot: int | None) -> str:
    """Short form used in telemetry counters: ``scan/3``, ``truth``."""
    return kind if robot is None else f"{kind}/{robot}"
