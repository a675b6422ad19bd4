"""Zenoh sessions, credentials and the router's access-control list, built from the fleet.

A *run directory* holds everything a run's processes need to authenticate::

    <run dir>/              0700
      run.json              fleet, robots, endpoint (no secrets)
      router/usrpwd.txt     the router's ``user:password`` dictionary (0600)
      credentials/<user>.json   one file per user (0600): user, password, fleet, endpoint

Users (roles) are ``world``, ``operator``, ``recorder`` and ``agent-1`` .. ``agent-N``. Each
process is handed the path of its *own* credentials file only, so no process can authenticate
as another. The router's access-control list (:func:`acl_rules`) is default-deny and allows
each user exactly the flows its role needs; "no inter-agent traffic" is enforced by the router,
not by convention.

Flows are seen from the router: a client's subscription declaration and its puts are
*ingress*, data the router delivers to a client is *egress*. Receiving a key therefore needs
``declare_subscriber`` ingress **and** ``put`` egress on that key; publishing needs ``put``
ingress. A denied operation is silent.

Every session is a client of one router, with multicast scouting and gossip off::

    with open_client(credentials_file) as session:
        transport = ZenohTransport(session)     # phalanx.runtime.transport
        ...

Never fork after a session is open; start processes with :mod:`subprocess`.
"""

from __future__ import annotations

import copy
import json
import os
import re
import secrets
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from phalanx.errors import InputError
from phalanx.wire import keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the router listens and clients connect unless told otherwise (loopback only)."""

WORLD = "world"
OPERATOR = "operator"
RECORDER = "recorder"
FIXED_USERS = (WORLD, OPERATOR, RECORDER)

CLIENT_LEASE_MS = 2000
"""Client transport lease [ms]: a hung client is declared gone after this long."""

CLIENT_RETRY = {"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 1.5}
"""How often a client tries its router again after losing it [ms]: at most every 0.5 s, so a
restarted router has every client back within a second of listening (Zenoh's default backs
off to 4 s)."""

RUN_FILE = "run.json"
DICTIONARY_FILE = Path("router") / "usrpwd.txt"
CREDENTIALS_DIR = "credentials"

_AGENT_USER = re.compile(r"^agent-([1-9][0-9]*)$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/.+:[0-9]+$")


def agent_user(robot: int) -> str:
    """The username of robot ``robot``'s agent process: ``agent-<robot>``."""
    if isinstance(robot, bool) or not isinstance(robot, int) or robot < 1:
        raise InputError(f"robot id {robot!r} must be an integer >= 1")
    return f"agent-{robot}"


def users(robots: list[int]) -> list[str]:
    """Every username of a fleet: the fixed roles, then one agent per robot id."""
    return [*FIXED_USERS, *(agent_user(r) for r in robots)]


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a Zenoh locator (``tcp/127.0.0.1:7447``)."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise InputError(f"endpoint {endpoint!r} is not a Zenoh locator; write it like {DEFAULT_ENDPOINT!r}")
    return endpoint


def _check_robots(robots) -> list[int]:
    out = []
    for r in robots:
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise InputError(f"robot id {r!r} must be an integer >= 1")
        out.append(r)
    if not out:
        raise InputError("a fleet needs at least one robot")
    if len(set(out)) != len(out):
        raise InputError(f"robot ids {out} contain duplicates; give each robot its own id")
    return sorted(out)


@dataclass(frozen=True)
class Credentials:
    """One user's credentials file: who it is, its password, and where its router is."""

    user: str
    password: str = field(repr=False)
    fleet: str
    endpoint: str
    path: Path | None = None


def load_credentials(path: str | Path) -> Credentials:
    """Read a credentials file written by :func:`create_run_dir`."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        return Credentials(
            user=str(data["user"]),
            password=str(data["password"]),
            fleet=keys.check_fleet(str(data["fleet"])),
            endpoint=check_endpoint(str(data["endpoint"])),
            path=p,
        )
    except FileNotFoundError:
        raise InputError(f"credentials file {p} does not exist; pass the path the launcher printed "
                         "(<run dir>/credentials/<user>.json)") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"credentials file {p} is not a Phalanx credentials file ({exc}); "
                         "create the run directory again") from None


@dataclass(frozen=True)
class RunDir:
    """A run directory: fleet, robot ids, router endpoint, and the users' credentials files.

    Only the launcher and the router read the whole directory; every other process is given
    its own :meth:`credentials_file`.
    """

    path: Path
    fleet: str
    robots: list[int]
    endpoint: str

    @property
    def users(self) -> list[str]:
        """Every user of this run (fixed roles first, then agents)."""
        return users(self.robots)

    @property
    def dictionary_file(self) -> Path:
        """The router's ``user:password`` dictionary file."""
        return self.path / DICTIONARY_FILE

    def credentials_file(self, user: str) -> Path:
        """Path of ``user``'s credentials file (give a process this path and nothing else)."""
        if user not in self.users:
            raise InputError(f"user {user!r} is not part of this run; users are {', '.join(self.users)}")
        return self.path / CREDENTIALS_DIR / f"{user}.json"

    def credentials(self, user: str) -> Credentials:
        """``user``'s credentials, read from its file."""
        return load_credentials(self.credentials_file(user))

    def password(self, user: str) -> str:
        """``user``'s password, read from its credentials file."""
        return self.credentials(user).password


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def create_run_dir(fleet: str, robots: list[int], endpoint: str = DEFAULT_ENDPOINT,
                   base: Path | None = None, *, path: Path | None = None) -> RunDir:
    """Create a run directory with a fresh random password for every user.

    ``base``: parent of a new uniquely named directory (default: the system temp dir).
    ``path``: create exactly this directory instead (it must not exist, or be empty).
    The directory is 0700, every file with a secret 0600. The router's dictionary has one
    ``user:password`` line per user and no comments (a ``#`` line breaks it).
    """
    fleet = keys.check_fleet(fleet)
    robots = _check_robots(robots)
    endpoint = check_endpoint(endpoint)
    if path is not None:
        root = Path(path)
        if root.exists() and any(root.iterdir()):
            raise InputError(f"run directory {root} exists and is not empty; pick a new path or delete it")
        root.mkdir(mode=0o700, parents=True, exist_ok=True)
    else:
        if base is not None:
            Path(base).mkdir(parents=True, exist_ok=True)
        root = Path(tempfile.mkdtemp(prefix=f"phalanx-{fleet}-", dir=base))
    os.chmod(root, 0o700)
    (root / DICTIONARY_FILE.parent).mkdir(mode=0o700)
    (root / CREDENTIALS_DIR).mkdir(mode=0o700)
    run = RunDir(path=root.resolve(), fleet=fleet, robots=robots, endpoint=endpoint)
    passwords = {u: secrets.token_urlsafe(24) for u in run.users}
    _write_private(run.dictionary_file, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    for u, pw in passwords.items():
        text = json.dumps({"user": u, "password": pw, "fleet": fleet, "endpoint": endpoint}, indent=2)
        _write_private(run.credentials_file(u), text + "\n")
    (run.path / RUN_FILE).write_text(
        json.dumps({"fleet": fleet, "robots": robots, "endpoint": endpoint}, indent=2) + "\n")
    return run


def load_run_dir(path: str | Path) -> RunDir:
    """Read a run directory written by :func:`create_run_dir`."""
    root = Path(path)
    try:
        data = json.loads((root / RUN_FILE).read_text())
        return RunDir(path=root.resolve(), fleet=keys.check_fleet(str(data["fleet"])),
                      robots=_check_robots(list(data["robots"])),
                      endpoint=check_endpoint(str(data["endpoint"])))
    except FileNotFoundError:
        raise InputError(f"{root} is not a run directory (no {RUN_FILE}); create one with "
                         "`phalanx router --run-dir DIR` or `phalanx up`") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{root / RUN_FILE} is damaged ({exc}); create the run directory again") from None


# --- access control -------------------------------------------------------------------------


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": key_exprs}


def _receive(prefix: str, key_exprs: list[str]) -> list[dict]:
    """Rules that let a user subscribe ``key_exprs`` and be delivered their samples."""
    return [_rule(f"{prefix}-subscribe", ["ingress"], ["declare_subscriber"], key_exprs),
            _rule(f"{prefix}-deliver", ["egress"], ["put"], key_exprs)]


def _publish(prefix: str, key_exprs: list[str], matching: list[str]) -> list[dict]:
    """Rules that let a user put on ``key_exprs``.

    ``matching`` are the key expressions whose subscriber declarations the router may pass on
    to the publisher (egress ``declare_subscriber``). Without them a *declared* publisher
    (``session.declare_publisher``) learns of no subscriber and stops sending after its first
    sample (measured; ``session.put`` is unaffected). A rule on ``cmd/3`` does not pass the
    world's ``cmd/*`` declaration, so ``matching`` is the kind-level wildcard (``cmd/*``): a
    publisher learns *that* the world or the recorder subscribes, never any data.
    """
    return [_rule(f"{prefix}-publish", ["ingress"], ["put"], key_exprs),
            _rule(f"{prefix}-matching", ["egress"], ["declare_subscriber"], matching)]


def user_rules(fleet: str, user: str) -> list[dict]:
    """The allow rules of one user (rule ids are prefixed with the user name)."""
    f = keys.check_fleet(fleet)
    if user == WORLD:
        world_out = [keys.scan(f, "*"), keys.truth(f), keys.world_meta(f)]
        return _receive(user, [keys.cmd(f, "*")]) + _publish(user, world_out, world_out)
    if user == OPERATOR:
        ops = [keys.op(f, "*")]
        return _receive(user, ops) + _publish(user, ops, ops)
    if user == RECORDER:
        return _receive(user, [keys.everything(f)])
    m = _AGENT_USER.match(user)
    if m:
        k = int(m.group(1))
        return (_receive(user, [keys.scan(f, k), keys.op(f, k)])
                + _publish(user, [keys.cmd(f, k), keys.telemetry(f, k)],
                           [keys.cmd(f, "*"), keys.telemetry(f, "*")]))
    raise InputError(f"unknown user {user!r}; users are world, operator, recorder, agent-<id>")


def acl_rules(fleet: str, robots: list[int]) -> dict:
    """The router's ``access_control`` section for a fleet: default deny, one policy per user.

    - ``agent-K``: subscribe + be delivered ``scan/K`` and ``op/K``; put ``cmd/K`` and
      ``telemetry/K``. Nothing else: not another robot's keys, not ``scan/*``.
    - ``world``: subscribe ``cmd/*``; put ``scan/*``, ``truth``, ``world/meta``.
    - ``operator``: put and subscribe ``op/*`` (it may republish what it last sent).
    - ``recorder``: subscribe everything under ``phalanx/<fleet>/**``; put nothing.

    Every publisher is also told about matching subscriptions at the kind level (egress
    ``declare_subscriber`` on ``cmd/*``, ``telemetry/*`` for agents), so declared publishers
    work. Subscribers that must see declared publishers subscribe per kind, not ``**``: see
    :func:`phalanx.wire.keys.record_key_exprs`.
    """
    robots = _check_robots(robots)
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for u in users(robots):
        r = user_rules(fleet, u)
        rules.extend(r)
        subjects.append({"id": u, "usernames": [u]})
        policies.append({"id": u, "rules": [x["id"] for x in r], "subjects": [u]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --- configs --------------------------------------------------------------------------------

_NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def router_config(run_dir: RunDir, *, listen: str | None = None,
                  dictionary_file: str | Path | None = None) -> dict:
    """The router's configuration as a plain, JSON-serialisable dict.

    Router mode, listening on ``listen`` (default ``run_dir.endpoint``; a container may pass
    ``tcp/0.0.0.0:7447``), multicast scouting and gossip off, timestamping off (no process may
    use Zenoh timestamps), usrpwd authentication against the run's dictionary, and the
    fleet's access-control list. Only keys the Python router and ``zenohd`` share.
    """
    return {
        "mode": "router",
        "listen": {"endpoints": [check_endpoint(listen or run_dir.endpoint)]},
        "scouting": copy.deepcopy(_NO_SCOUTING),
        "timestamping": {"enabled": {"router": False, "peer": False, "client": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary_file or run_dir.dictionary_file)}}},
        "access_control": acl_rules(run_dir.fleet, run_dir.robots),
    }


def router_config_json5(run_dir: RunDir, **overrides: Any) -> str:
    """The router configuration as json5 text (strict JSON, which is valid json5).

    This is what ``phalanx router --print-config`` prints; ``zenohd -c FILE`` reads it.
    ``overrides`` are passed to :func:`router_config`.
    """
    return json.dumps(router_config(run_dir, **overrides), indent=2) + "\n"


def _config(data: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(data))


def client_config_dict(credentials: Credentials, endpoint: str | None = None,
                       connect_timeout_ms: int = 0) -> dict:
    """A client configuration as a dict (see :func:`client_config`)."""
    data: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [check_endpoint(endpoint or credentials.endpoint)], "retry": dict(CLIENT_RETRY)},
        "scouting": copy.deepcopy(_NO_SCOUTING),
        "transport": {
            "auth": {"usrpwd": {"user": credentials.user, "password": credentials.password}},
            "link": {"tx": {"lease": CLIENT_LEASE_MS}},
        },
    }
    if connect_timeout_ms:
        if connect_timeout_ms < 0:
            raise InputError(f"connect timeout {connect_timeout_ms} ms must be >= 0")
        data["connect"]["timeout_ms"] = int(connect_timeout_ms)
    return data


def client_config(run_dir: RunDir, user: str, credentials_file: str | Path | None = None, *,
                  endpoint: str | None = None, connect_timeout_ms: int = 0) -> zenoh.Config:
    """A client configuration for ``user``: connect to the run's router, scouting off,
    usrpwd credentials, lease :data:`CLIENT_LEASE_MS`.

    ``credentials_file`` defaults to the run directory's file for ``user``. With
    ``connect_timeout_ms`` 0 (default) opening fails at once if the router is not there;
    a positive value keeps retrying that long [ms] (a process started just before its router).
    """
    creds = load_credentials(credentials_file or run_dir.credentials_file(user))
    if creds.user != user:
        raise InputError(f"credentials file {creds.path} belongs to {creds.user!r}, not {user!r}")
    return _config(client_config_dict(creds, endpoint or run_dir.endpoint, connect_timeout_ms))


def client_config_from_credentials(credentials_file: str | Path, endpoint: str | None = None,
                                   connect_timeout_ms: int = 0) -> zenoh.Config:
    """A client configuration from a credentials file alone (what a process shell is given).

    ``endpoint`` overrides the router endpoint written in the file (e.g. inside a container).
    """
    return _config(client_config_dict(load_credentials(credentials_file), endpoint, connect_timeout_ms))


def open_session(run_dir_or_config: RunDir | zenoh.Config | str | Path, user: str | None = None, **kwargs: Any) -> zenoh.Session:
    """Open a Zenoh session; use it as ``with open_session(run_dir, "world") as session:``.

    Accepts a :class:`RunDir` (or its path) plus ``user`` (keyword arguments go to
    :func:`client_config`), or a ready :class:`zenoh.Config`. A wrong password or a missing
    router raises :class:`zenoh.ZError` at once.
    """
    if isinstance(run_dir_or_config, zenoh.Config):
        return zenoh.open(run_dir_or_config)
    run = run_dir_or_config if isinstance(run_dir_or_config, RunDir) else load_run_dir(run_dir_or_config)
    if user is None:
        raise InputError("open_session needs the user to open a run directory's session as")
    return zenoh.open(client_config(run, user, **kwargs))


def open_client(credentials_file: str | Path, endpoint: str | None = None,
                connect_timeout_ms: int = 0) -> zenoh.Session:
    """Open a client session from a credentials file path (and an optional endpoint override).

    The entry point every process shell uses: ``with open_client(args.credentials) as s:``.
    """
    return zenoh.open(client_config_from_credentials(credentials_file, endpoint, connect_timeout_ms))
