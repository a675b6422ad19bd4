"""Zenoh sessions, credentials and the router's access-control list, built from the fleet.

A *run directory* holds everything a run's processes need to authenticate::

    <run dir>/              0700
      run.json              fleet, robots, endpoint (no secrets)
      router/usrpwd.txt     the router's ``user:password`` dictionary (0600)
      router/usrpwd-<site>.txt  a site router's dictionary: its agents only (several hosts)
      router/sessions.json  user -> session id of the world, keeper, recorder and every agent (0600; the ACL's ids)
      router/sessions-<site>.json  a site router's: its agents only (several hosts)
      credentials/<user>.json   one file per user (0600): user, password, fleet, endpoint

Users are those of the role table (:mod:`phalanx.roles`): ``world``, ``keeper``, ``operator``, ``recorder``,
``status``, ``view``, ``monitor``, ``agent-1`` .. ``agent-N`` and, for a
fleet over several hosts, ``router-<site>`` per site router (docs/DEPLOY.md). Each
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
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from phalanx import roles
from phalanx.errors import InputError
from phalanx.wire import keys

if TYPE_CHECKING:
    from phalanx.scenario.schema import Scenario

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the router listens and clients connect unless told otherwise (loopback only)."""

WORLD = roles.WORLD.user or "world"
KEEPER = roles.KEEPER.user or "keeper"
OPERATOR = roles.OPERATOR.user or "operator"
RECORDER = roles.RECORDER.user or "recorder"
STATUS = roles.STATUS.user or "status"
VIEW = roles.VIEW.user or "view"
FIXED_USERS = roles.FIXED_USERS
"""The users that are not per robot, from the role table."""

CLIENT_LEASE_MS = 2000
"""Client transport lease [ms]: a hung client is declared gone after this long."""

ACCEPT_TIMEOUT_MS = 2000
"""Router: a connection must finish its Zenoh handshake (with its password) within this [ms]
or it is closed. Zenoh's default is 10 s, so each idle connection an attacker opens holds a
pending slot five times longer. A real login takes a few ms on loopback, a few round trips on a
LAN (docs/DEPLOY.md)."""

ACCEPT_PENDING = 4096
"""Router: connections allowed in the handshake at once (Zenoh's default: 100). Beyond it
new connections are closed unanswered, a legitimate login's included, so it is set far above
what one attacking host holds without raising its file limit (1024 by default); the router
raises its own file limit to fit (docs/DEPLOY.md)."""

MAX_SESSIONS = 256
"""Router: authenticated sessions alive at once (Zenoh's default: 1000), at least: a fleet's
router allows :func:`max_sessions` of its size. A fleet needs one per process plus operator
verbs; only holders of a password can use these slots."""

CONNECT_TIMEOUT_MS = 10000
"""A process of a run keeps trying to reach its router this long [ms] at start-up, at least
(:func:`connect_timeout_ms` of the fleet's size)."""


def max_sessions(robots: int) -> int:
    """The router's session cap for a fleet of ``robots``: every process of the run (an agent
    per robot, the fixed users: world, recorder, keeper, view, monitor, replay) twice over,
    since a restarted process's old session lingers until its lease lapses, plus 64 for operator
    verbs and ``phalanx topic``; never below :data:`MAX_SESSIONS`. 588 at 256 robots with six fixed users."""
    return max(MAX_SESSIONS, 2 * (int(robots) + len(FIXED_USERS)) + 64)


def accept_timeout_ms(robots: int) -> int:
    """The router's handshake timeout for a fleet of ``robots`` [ms]: :data:`ACCEPT_TIMEOUT_MS`
    plus 20 ms per robot (7.1 s at 256). After a router restart every client logs in again at
    once, and on a loaded machine a handshake waits for the router's turn on a core: one closed
    for its timeout is retried from the start, so a timeout too short for the load turns into
    a storm of retries (measured at 256 on an overloaded machine with 4.6 s: 80-135 failed
    logins per 10 s and 33 agents gave up). An idle connection still holds its pending slot
    for seconds, not Zenoh's default 10 s."""
    return ACCEPT_TIMEOUT_MS + 20 * int(robots)


def connect_timeout_ms(robots: int) -> int:
    """How long a process of a fleet of ``robots`` tries to reach its router at start-up [ms]:
    :data:`CONNECT_TIMEOUT_MS` plus 200 ms per robot (61 s at 256), so that the last agents
    of a large fleet's start-up, or all of them after a router restart, are not given up on
    while the router works through the logins before theirs."""
    return CONNECT_TIMEOUT_MS + 200 * int(robots)


ROUTER_LEASE_MS = 4000
"""Router-to-router transport lease [ms] (Zenoh's default: 10 s): an uplink cut for longer than
this is closed and the site router reconnects by itself once the link is back."""

KEY_RATE_LIMIT_HZ = 1000.0
"""Router: puts per second [1/s] it takes from any one session on each robot's ROS 2 topic
(Zenoh's ``downsampling``, on ingress); more are dropped before they are routed. The world's
fleet-wide keys (``truth``, ``world/meta``, ``world/shape``) are not limited: only the world,
bound to one session, writes them, and the router times a put's arrival, so a backlog the
world's link sends in one batch (during a flood on another key) lost a truth sample at 1000/s."""

ROBOT_KEY_RATE_LIMIT_HZ = 200.0
"""Router: the same for each robot's keys (``cmd/K``, ``op/K``, ``telemetry/K``, ``scan/K``):
forty times the paper's 5 Hz loop, and room for a loop at 50 Hz with two commands a tick. A
writer flooding its own key (200k puts/s and more) reaches its subscribers at this rate, which
the world decodes without falling behind (docs/DEPLOY.md)."""

CLIENT_RETRY = {"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 1.5}
"""How often a client tries its router again after losing it [ms]: at most every 0.5 s, so a
restarted router has every client back within a second of listening (Zenoh's default backs
off to 4 s)."""

RUN_FILE = "run.json"
DICTIONARY_FILE = Path("router") / "usrpwd.txt"
SESSIONS_FILE = Path("router") / "sessions.json"
"""The router's copy of the session ids its ACL binds users to (:func:`session_bound`): the
router reads its own directory and run.json only, never the users' credentials files (a
router's container and the hub of several hosts have none of them)."""
CREDENTIALS_DIR = "credentials"

SITE_USER_PREFIX = "router-"

_AGENT_USER = re.compile(r"^agent-([1-9][0-9]*)$")
_SITE_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/.+:[0-9]+$")


def agent_user(robot: int) -> str:
    """The username of robot ``robot``'s agent process: ``agent-<robot>``."""
    if isinstance(robot, bool) or not isinstance(robot, int) or robot < 1:
        raise InputError(f"robot id {robot!r} must be an integer >= 1")
    return f"agent-{robot}"


def site_user(site: str) -> str:
    """The username site router ``site`` authenticates with at the hub: ``router-<site>``."""
    if not isinstance(site, str) or not _SITE_NAME.match(site):
        raise InputError(
            f"site router name {site!r} must be 1-32 lowercase letters, digits, '-' or '_' (e.g. robots-a)"
        )
    return f"{SITE_USER_PREFIX}{site}"


def users(robots: list[int], sites: dict[str, list[int]] | None = None) -> list[str]:
    """Every username of a fleet: the fixed roles, one agent per robot id, one per site router."""
    return [*FIXED_USERS, *(agent_user(r) for r in robots), *(site_user(e) for e in (sites or {}))]


def check_sites(sites: dict[str, list[int]] | None, robots: list[int]) -> dict[str, list[int]]:
    """Validate site routers: name -> the robot ids whose agents run behind it (each robot at most once)."""
    out: dict[str, list[int]] = {}
    seen: dict[int, str] = {}
    for name, ids in (sites or {}).items():
        site_user(name)
        ids = _check_robots(list(ids))
        for r in ids:
            if r not in robots:
                raise InputError(f"site router {name!r}: robot {r} is not in the fleet (robots {robots})")
            if r in seen:
                raise InputError(f"robot {r} is behind two site routers ({seen[r]!r} and {name!r}); give it one")
            seen[r] = name
        out[name] = ids
    return out


def parse_site(text: str) -> tuple[str, list[int]]:
    """``"robots-a=1,2,3"`` -> ``("robots-a", [1, 2, 3])`` (the ``--sites`` option of ``phalanx router``)."""
    name, sep, ids = str(text).partition("=")
    try:
        robots = [int(x) for x in ids.split(",") if x.strip()]
    except ValueError:
        robots = []
    if not sep or not robots:
        raise InputError(f"site {text!r} must read NAME=ID,ID,... (e.g. robots-a=1,2,3)")
    site_user(name)
    return name, robots


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a Zenoh locator (``tcp/127.0.0.1:7447``)."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise InputError(f"endpoint {endpoint!r} is not a Zenoh locator; write it like {DEFAULT_ENDPOINT!r}")
    return endpoint


def _check_robots(robots: Iterable[object]) -> list[int]:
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


_SESSION_ID = re.compile(r"^[1-9a-f][0-9a-f]{31}$")
_CLIENT_TLS = ("root_ca_certificate", "connect_certificate", "connect_private_key")
_ROUTER_TLS = ("root_ca_certificate", "listen_certificate", "listen_private_key")


def _tls_files(value: object, names: tuple[str, ...]) -> dict[str, str]:
    """A ``tls`` entry of a credentials or run file: exactly ``names``, each a file path."""
    if not isinstance(value, dict) or sorted(value) != sorted(names):
        raise ValueError(f"tls must name exactly {', '.join(names)}")
    return {k: str(value[k]) for k in names}


SESSION_BOUND_USERS = (WORLD, KEEPER, RECORDER)
"""The fixed users that are one process each (with every agent): :func:`session_bound`."""


def session_bound(user: str) -> bool:
    """Whether ``user`` is one process, so its credentials bind it to one session id.

    The world, the keeper, the recorder and every agent are one process each: the router's
    ACL grants their rules only to a session whose Zenoh id is the one in their credentials
    file, and Zenoh admits one transport per id. So a second session with the same file is
    refused at its handshake, and one with the password alone (any other id) matches no
    subject and may do nothing. A restarted process (the same file, once the router has closed
    the dead one's transport) is admitted again. The operator, up's status, the view and the
    monitor are people's tools that may run several at once, and stay bound to their password
    only."""
    return user in SESSION_BOUND_USERS or bool(_AGENT_USER.match(user))


def new_session_id() -> str:
    """A fresh random Zenoh session id: 32 hex digits, the first not 0 (Zenoh prints ids
    without leading zeros, so the ACL and the id the router shows are the same text)."""
    while True:
        sid = secrets.token_hex(16)
        if sid[0] != "0":
            return sid


@dataclass(frozen=True)
class Credentials:
    """One user's credentials file: who it is, its password, where its router is, and for a
    single-process user (:func:`session_bound`) the Zenoh session id it must connect as."""

    user: str
    password: str = field(repr=False)
    fleet: str
    endpoint: str
    path: Path | None = None
    session_id: str | None = None
    tls: dict[str, str] | None = None
    """With TLS (:func:`enable_tls`): Zenoh's ``transport.link.tls`` keys for this client
    (``root_ca_certificate``, ``connect_certificate``, ``connect_private_key``: file paths)."""


def load_credentials(path: str | Path) -> Credentials:
    """Read a credentials file written by :func:`create_run_dir`."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        session_id = data["session_id"] if "session_id" in data else None  # files of older runs have none
        if session_id is not None and not _SESSION_ID.match(str(session_id)):
            raise ValueError(f"session_id {session_id!r} is not 32 hex digits")
        return Credentials(
            user=str(data["user"]),
            password=str(data["password"]),
            fleet=keys.check_fleet(str(data["fleet"])),
            endpoint=check_endpoint(str(data["endpoint"])),
            path=p,
            session_id=None if session_id is None else str(session_id),
            tls=_tls_files(data["tls"], _CLIENT_TLS) if "tls" in data else None,
        )
    except FileNotFoundError:
        raise InputError(
            f"credentials file {p} does not exist; pass the path the launcher printed "
            "(<run dir>/credentials/<user>.json)"
        ) from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(
            f"credentials file {p} is not a Phalanx credentials file ({exc}); create the run directory again"
        ) from None


@dataclass(frozen=True)
class Ros2Keys:
    """One robot's ROS 2 key expressions, when its agent is on the ROS 2 port (docs/ROBOTS.md):
    the data keys of its ``scan``, ``cmd_vel`` and ``odom`` topics and of ``/tf``, and what
    matches the liveliness tokens of its agent's node, its stand-in's node and the world's node."""

    scan: str
    cmd_vel: str
    odom: str
    tf: str
    agent_tokens: str
    robot_tokens: str
    world_tokens: str


def fleet_ros2_keys(scenario: Scenario) -> dict[int, Ros2Keys]:
    """Each robot's :class:`Ros2Keys` when ``scenario``'s agents are on the ROS 2 port, else empty."""
    if scenario.port.kind != "ros2":
        return {}
    from phalanx.runtime.ros2_robots import ros2_keys  # rosbags: only when the agents are on ROS 2

    return ros2_keys(scenario)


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
    sites: dict[str, list[int]] = field(default_factory=dict)
    """Site routers (one per host of agents; name -> robot ids behind it); empty on one host."""
    ros2: dict[int, Ros2Keys] = field(default_factory=dict)
    """Per robot, its ROS 2 keys when the agents are on the ROS 2 port; empty otherwise."""
    tls: dict[str, str] | None = None
    """With TLS (:func:`enable_tls`, :func:`enable_site_tls`): the hub router's ``transport.link.tls`` files."""
    tls_users: list[str] | None = None
    """The users whose links are TLS with a client certificate: None for every user
    (:func:`enable_tls`), the site routers only with :func:`enable_site_tls`."""

    @property
    def users(self) -> list[str]:
        """Every user of this run (fixed roles first, then agents, then site routers)."""
        return users(self.robots, self.sites)

    @property
    def dictionary_file(self) -> Path:
        """The router's ``user:password`` dictionary file."""
        return self.path / DICTIONARY_FILE

    def site_dictionary_file(self, site: str) -> Path:
        """Site router ``site``'s dictionary: only the agents behind it (copy this one to its host)."""
        if site not in self.sites:
            raise InputError(f"site router {site!r} is not part of this run (sites: {', '.join(self.sites) or 'none'})")
        return self.path / DICTIONARY_FILE.parent / f"usrpwd-{site}.txt"

    @property
    def sessions_file(self) -> Path:
        """The router's ``user -> session id`` file (:func:`session_bound` users)."""
        return self.path / SESSIONS_FILE

    def site_sessions_file(self, site: str) -> Path:
        """Site router ``site``'s session ids: only the agents behind it (copy it with its dictionary)."""
        self.site_dictionary_file(site)  # checks the site
        return self.path / SESSIONS_FILE.parent / f"sessions-{site}.json"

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

    def session_ids(self, site: str | None = None) -> dict[str, str]:
        """user -> the session id its credentials bind it to (single-process users of new runs),
        as the router reads it: from :meth:`sessions_file` (``site``: :meth:`site_sessions_file`,
        that site's agents only). A run directory without that file (made before it existed)
        has the ids in the credentials files only: they are read from there."""
        path = self.sessions_file if site is None else self.site_sessions_file(site)
        wanted = self.users if site is None else [agent_user(r) for r in self.sites[site]]
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            out = {}
            for u in wanted:
                sid = self.credentials(u).session_id
                if sid is not None:
                    out[u] = sid
            return out
        except ValueError as exc:
            raise InputError(f"{path} is damaged ({exc}); create the run directory again") from None
        if not isinstance(data, dict) or not all(
            u in wanted and isinstance(sid, str) and _SESSION_ID.match(sid) for u, sid in data.items()
        ):
            raise InputError(
                f"{path} is damaged (want user -> 32 hex digits for users of this run); create the run directory again"
            )
        return dict(data)


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def create_run_dir(
    fleet: str,
    robots: list[int],
    endpoint: str = DEFAULT_ENDPOINT,
    base: Path | None = None,
    *,
    path: Path | None = None,
    sites: dict[str, list[int]] | None = None,
    ros2: dict[int, Ros2Keys] | None = None,
) -> RunDir:
    """Create a run directory with a fresh random password for every user.

    ``ros2``: each robot's ROS 2 keys when the agents are on the ROS 2 port (the ACL then gives
    agents and world those instead of ``scan/K`` and ``cmd/K``).

    ``sites``: site routers of a fleet spread over several hosts (name -> the robot ids whose
    agents connect to it); each gets a ``router-<name>`` user to authenticate at the hub.

    ``base``: parent of a new uniquely named directory (default: the system temp dir).
    ``path``: create exactly this directory instead (it must not exist, or be empty).
    The directory is 0700, every file with a secret 0600. The router's dictionary has one
    ``user:password`` line per user and no comments (a ``#`` line breaks it).
    """
    fleet = keys.check_fleet(fleet)
    robots = _check_robots(robots)
    endpoint = check_endpoint(endpoint)
    sites = check_sites(sites, robots)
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
    ros2 = dict(ros2 or {})
    run = RunDir(path=root.resolve(), fleet=fleet, robots=robots, endpoint=endpoint, sites=sites, ros2=ros2)
    passwords = {u: secrets.token_urlsafe(24) for u in run.users}
    _write_private(run.dictionary_file, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    for site, ids in sites.items():
        local = [agent_user(r) for r in ids]
        _write_private(run.site_dictionary_file(site), "".join(f"{u}:{passwords[u]}\n" for u in local))
    session_ids = {u: new_session_id() for u in passwords if session_bound(u)}
    for u, pw in passwords.items():
        entry: dict[str, Any] = {"user": u, "password": pw, "fleet": fleet, "endpoint": endpoint}
        if u in session_ids:
            entry["session_id"] = session_ids[u]
        _write_private(run.credentials_file(u), json.dumps(entry, indent=2) + "\n")
    _write_private(run.sessions_file, json.dumps(session_ids, indent=2) + "\n")
    for site, ids in sites.items():
        behind = {agent_user(r): session_ids[agent_user(r)] for r in ids}
        _write_private(run.site_sessions_file(site), json.dumps(behind, indent=2) + "\n")
    meta: dict[str, Any] = {"fleet": fleet, "robots": robots, "endpoint": endpoint}
    if sites:
        meta["sites"] = sites
    if ros2:
        meta["ros2"] = {str(r): vars(k) for r, k in ros2.items()}
    (run.path / RUN_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    return run


def load_run_dir(path: str | Path) -> RunDir:
    """Read a run directory written by :func:`create_run_dir`."""
    root = Path(path)
    try:
        data = json.loads((root / RUN_FILE).read_text())
        robots = _check_robots(list(data["robots"]))
        return RunDir(
            path=root.resolve(),
            fleet=keys.check_fleet(str(data["fleet"])),
            robots=robots,
            endpoint=check_endpoint(str(data["endpoint"])),
            sites=check_sites(dict(data.get("sites", data.get("edges", {}))), robots),  # "edges": their first name
            ros2={int(r): Ros2Keys(**k) for r, k in dict(data.get("ros2", {})).items()},
            tls=_tls_files(data["tls"], _ROUTER_TLS) if "tls" in data else None,
            tls_users=[str(u) for u in data["tls_users"]] if "tls_users" in data else None,
        )
    except FileNotFoundError:
        raise InputError(
            f"{root} is not a run directory (no {RUN_FILE}); create one with "
            "`phalanx router --run-dir DIR` or `phalanx up`"
        ) from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{root / RUN_FILE} is damaged ({exc}); create the run directory again") from None


def enable_tls(
    run_dir: RunDir, ca: Path, router: tuple[Path, Path], clients: dict[str, tuple[Path, Path]], endpoint: str
) -> RunDir:
    """Turn ``run_dir`` into a TLS run with client certificates (Zenoh's own mutual TLS).

    ``ca``: the certificate authority's certificate (PEM) that signed every other one;
    ``router``: the router's ``(certificate, private key)``, its certificate naming the address
    clients connect to; ``clients``: per user ``(certificate, private key)`` whose common name is
    the user's name (``agent-2``). ``endpoint`` is the router's ``tls/<host>:<port>``. Writes the
    paths into ``run.json`` and every user's credentials file; the router then requires a client
    certificate signed by ``ca`` on every link and its ACL matches each user's certificate's
    common name as well as its password (and session id). Every user needs a certificate.
    """
    endpoint = check_endpoint(endpoint)
    if not endpoint.startswith("tls/"):
        raise InputError(f"TLS endpoint {endpoint!r}: give tls/<host>:<port>")
    if run_dir.sites:
        raise InputError(
            "enable_tls is for the clients of one router; a run with site routers runs their links "
            "to the hub over TLS with enable_site_tls (docs/DEPLOY.md)"
        )
    missing = [u for u in run_dir.users if u not in clients]
    if missing:
        raise InputError(f"TLS needs a client certificate for every user; missing: {', '.join(missing)}")
    files = [ca, *router, *(p for pair in clients.values() for p in pair)]
    absent = [str(p) for p in files if not Path(p).is_file()]
    if absent:
        raise InputError(f"TLS files not found: {', '.join(absent)}")
    meta = json.loads((run_dir.path / RUN_FILE).read_text())
    meta["endpoint"] = endpoint
    meta["tls"] = dict(zip(_ROUTER_TLS, (str(Path(ca).resolve()), *(str(Path(p).resolve()) for p in router))))
    (run_dir.path / RUN_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    for user in run_dir.users:
        path = run_dir.credentials_file(user)
        entry = json.loads(path.read_text())
        cert, key = clients[user]
        entry["endpoint"] = endpoint
        entry["tls"] = dict(
            zip(_CLIENT_TLS, (str(Path(ca).resolve()), str(Path(cert).resolve()), str(Path(key).resolve())))
        )
        _write_private(path, json.dumps(entry, indent=2) + "\n")
    return load_run_dir(run_dir.path)


def enable_site_tls(run_dir: RunDir, ca: Path, hub: tuple[Path, Path], sites: dict[str, tuple[Path, Path]]) -> RunDir:
    """Run the links between the hub and its site routers over Zenoh's mutual TLS.

    ``ca``: the certificate authority's certificate (PEM) that signed the others; ``hub``: the
    hub router's ``(certificate, private key)``, naming the addresses site routers connect to;
    ``sites``: per site router of the run, its ``(certificate, private key)`` whose common name
    is its user (``router-robots-a``). Everything on one host (the hub's world, keeper,
    recorder, a site's agents) stays on loopback TCP: the hub listens on ``tls/<address>`` for
    its sites (``phalanx router --listen tls/10.0.0.1:7447``) and requires a client certificate
    signed by ``ca`` there; each site router connects with its own (``--connect
    tls/10.0.0.1:7447``), and the hub's ACL matches a site router by its certificate's common
    name as well as its password. Writes the paths into ``run.json`` and each site router's
    credentials file; every site needs a certificate.
    """
    wanted = sorted(run_dir.sites)
    if run_dir.tls is not None:
        raise InputError(f"{run_dir.path} is a TLS run already; create the run directory again")
    if not wanted:
        raise InputError("TLS for site routers needs a run with site routers (phalanx router --sites NAME=ID,ID)")
    if sorted(sites) != wanted:
        raise InputError(
            f"TLS for site routers needs one certificate per site router of the run ({', '.join(wanted)}); "
            f"given: {', '.join(sorted(sites)) or 'none'}"
        )
    files = [ca, *hub, *(p for pair in sites.values() for p in pair)]
    absent = [str(p) for p in files if not Path(p).is_file()]
    if absent:
        raise InputError(f"TLS files not found: {', '.join(absent)}")
    resolved = str(Path(ca).resolve())
    meta = json.loads((run_dir.path / RUN_FILE).read_text())
    meta["tls"] = dict(zip(_ROUTER_TLS, (resolved, *(str(Path(p).resolve()) for p in hub))))
    meta["tls_users"] = [site_user(s) for s in wanted]
    (run_dir.path / RUN_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    for site, (cert, key) in sites.items():
        path = run_dir.credentials_file(site_user(site))
        entry = json.loads(path.read_text())
        entry["tls"] = dict(zip(_CLIENT_TLS, (resolved, str(Path(cert).resolve()), str(Path(key).resolve()))))
        _write_private(path, json.dumps(entry, indent=2) + "\n")
    return load_run_dir(run_dir.path)


# --- access control -------------------------------------------------------------------------


def _rule(rule_id: str, flows: list[str], messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": key_exprs}


def _receive(prefix: str, key_exprs: list[str]) -> list[dict[str, Any]]:
    """Rules that let a user subscribe ``key_exprs`` and be delivered their samples."""
    return [
        _rule(f"{prefix}-subscribe", ["ingress"], ["declare_subscriber"], key_exprs),
        _rule(f"{prefix}-deliver", ["egress"], ["put"], key_exprs),
    ]


def _publish(prefix: str, key_exprs: list[str], matching: list[str]) -> list[dict[str, Any]]:
    """Rules that let a user put on ``key_exprs``.

    ``matching`` are the key expressions whose subscriber declarations the router may pass on
    to the publisher (egress ``declare_subscriber``). Without them a *declared* publisher
    (``session.declare_publisher``) learns of no subscriber and stops sending after its first
    sample (measured; ``session.put`` is unaffected). A rule on ``cmd/3`` does not pass the
    world's ``cmd/*`` declaration, so ``matching`` is the kind-level wildcard (``cmd/*``): a
    publisher learns *that* the world or the recorder subscribes, never any data.
    """
    return [
        _rule(f"{prefix}-publish", ["ingress"], ["put"], key_exprs),
        _rule(f"{prefix}-matching", ["egress"], ["declare_subscriber"], matching),
    ]


def _alive(prefix: str, fleet: str, user: str) -> list[dict[str, Any]]:
    """The rule that lets a user declare the liveliness token of its own sessions only."""
    return [_rule(f"{prefix}-alive", ["ingress"], ["liveliness_token"], [keys.alive(fleet, user)])]


def _watch_alive(prefix: str, fleet: str) -> list[dict[str, Any]]:
    """Rules that let a user follow every session's liveliness token (who is logged in)."""
    every = [keys.alive(fleet, "*", "*")]
    return [
        _rule(f"{prefix}-watch-alive", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], every),
        _rule(f"{prefix}-alive-tokens", ["egress"], ["liveliness_token", "reply"], every),
    ]


def _tokens(prefix: str, key_exprs: list[str]) -> list[dict[str, Any]]:
    """The rule that lets a user declare ROS 2 liveliness tokens matching ``key_exprs``."""
    return [_rule(f"{prefix}-ros2-tokens", ["ingress"], ["liveliness_token"], key_exprs)]


def _watch_ros2(prefix: str, ros2: dict[int, Ros2Keys]) -> list[dict[str, Any]]:
    """Rules that let a ROS 2 tool (with the view's credentials) see the robots: their tokens
    (``ros2 node list``, ``ros2 topic list``) and their topics (``ros2 topic echo``)."""
    graph = sorted({k.tf.split("/", 1)[0] for k in ros2.values()})
    every = [f"@ros2_lv/{domain}/**" for domain in graph]
    topics = sorted({x for k in ros2.values() for x in (k.scan, k.cmd_vel, k.odom, k.tf)})
    return _receive(f"{prefix}-ros2", topics) + [
        _rule(f"{prefix}-ros2-watch", ["ingress"], ["declare_liveliness_subscriber", "liveliness_query"], every),
        _rule(f"{prefix}-ros2-graph", ["egress"], ["liveliness_token", "reply"], every),
    ]


def _ros2_rules(user: str, k: int | None, ros2: dict[int, Ros2Keys]) -> list[dict[str, Any]]:
    if user == WORLD:
        out = sorted({x for r in ros2.values() for x in (r.scan, r.odom, r.tf)})
        tokens = sorted({x for r in ros2.values() for x in (r.robot_tokens, r.world_tokens)})
        cmds = sorted(r.cmd_vel for r in ros2.values())
        return _receive(f"{user}-ros2", cmds) + _publish(f"{user}-ros2", out, out) + _tokens(user, tokens)
    if user == VIEW:
        return _watch_ros2(user, ros2)
    if k is not None and k in ros2:
        r = ros2[k]
        return (
            _receive(f"{user}-ros2", [r.scan])
            + _publish(f"{user}-ros2", [r.cmd_vel], [r.cmd_vel])
            + _tokens(user, [r.agent_tokens])
        )
    return []


def user_rules(fleet: str, user: str, ros2: dict[int, Ros2Keys] | None = None) -> list[dict[str, Any]]:
    """The allow rules of one user (rule ids are prefixed with the user name), derived from the
    role table (:data:`phalanx.roles.ROLES`): subscribe exactly what the user's roles read, put
    exactly what they write, told of matching subscriptions at the kind level.

    ``ros2``: per robot, its ROS 2 keys when the agents are on the ROS 2 port. Agent K's ``scan``
    and ``cmd`` then travel as robot K's ROS 2 topics only: it is given those (and its node's
    tokens) instead of ``scan/K`` and ``cmd/K``; the world also gets every robot's ROS 2 keys,
    the view (for ROS 2 tools) the ROS 2 graph.
    """
    f = keys.check_fleet(fleet)
    m = _AGENT_USER.match(user)
    robot = int(m.group(1)) if m else None
    if not roles.roles_of_user(user):
        raise InputError(f"unknown user {user!r}; users are {', '.join(roles.FIXED_USERS)}, agent-<id>")
    allowed = roles.user_keys(f, user, robot)
    reads, writes, matching = allowed.reads, allowed.writes, allowed.matching
    ros2 = ros2 or {}
    if robot is not None and robot in ros2:  # the ROS 2 port: its scans and velocity are ROS 2 topics
        replaced = {keys.scan(f, robot), keys.cmd(f, robot), keys.cmd(f, "*")}
        reads, writes, matching = ([x for x in xs if x not in replaced] for xs in (reads, writes, matching))
    out: list[dict[str, Any]] = []
    if reads:
        out += _receive(user, reads)
    if writes:
        out += _publish(user, writes, matching)
    out += _alive(user, f, user)
    if any(r.watches_sessions for r in roles.roles_of_user(user)):
        out += _watch_alive(user, f)
    if ros2:
        out += _ros2_rules(user, robot, ros2)
    return out


def _mirror(rule: dict[str, Any], prefix: str) -> dict[str, Any]:
    """The same flows seen from the other end of a link (ingress <-> egress)."""
    swap = {"ingress": "egress", "egress": "ingress"}
    return {**rule, "id": f"{prefix}-{rule['id']}", "flows": [swap[x] for x in rule["flows"]]}


def _subject(user: str, session_ids: dict[str, str] | None, tls: bool = False) -> dict[str, Any]:
    """The ACL subject of ``user``: its username, its session id when it is bound to one, and
    with ``tls`` its client certificate's common name (the user's name)."""
    subject: dict[str, Any] = {"id": user, "usernames": [user]}
    if tls:
        subject["cert_common_names"] = [user]
    sid = (session_ids or {}).get(user)
    if sid is not None:
        subject["zids"] = [sid]
    return subject


def acl_rules(
    fleet: str,
    robots: list[int],
    sites: dict[str, list[int]] | None = None,
    session_ids: dict[str, str] | None = None,
    ros2: dict[int, Ros2Keys] | None = None,
    tls: bool = False,
    tls_users: list[str] | None = None,
) -> dict[str, Any]:
    """The router's ``access_control`` section for a fleet: default deny, one policy per user.

    - ``agent-K``: subscribe + be delivered ``scan/K`` and ``op/K``; put ``cmd/K`` and
      ``telemetry/K``. Nothing else: not another robot's keys, not ``scan/*``.
    - ``world``: subscribe ``cmd/*``; put ``scan/*``, ``truth``, ``world/meta``, ``world/shape``.
    - ``operator``: put and subscribe ``op/*`` (it may republish what it last sent); subscribe
      ``telemetry/*`` (to confirm that every robot took a command) and ``world/shape`` (the
      fleet's desired shape and limits). Not ``world/meta`` or ``truth``: the operator never
      receives ground truth (biases, poses).
    - ``keeper`` (the keeper and the script player): put and subscribe ``op/*``, subscribe
      ``world/shape`` (world time, for the script).
    - ``recorder``: subscribe every kind under ``phalanx/<fleet>/``; put nothing.
    - ``status`` (``up``'s status): subscribe ``telemetry/*``, ``truth`` and ``op/*``; put
      nothing; follow every session's liveliness token (who is logged in).
    - ``view``: subscribe ``truth``, ``world/meta``, ``telemetry/*`` and ``scan/*``; put
      nothing (its joystick publishes with the operator's credentials, when given them).
    - every user: declare the liveliness token ``alive/<user>/<zid>`` of its own sessions.
    - ``router-<site>`` (``sites``): a site router carries the flows of the agents behind it,
      exactly the union of their rules and nothing more.
    - ``session_ids`` (user -> id, :func:`session_bound` users): that user's rules apply only
      to the session with that Zenoh id, so at most one session holds them.
    - ``ros2`` (agents on the ROS 2 port): ``agent-K`` subscribes its robot's ROS 2 scan and
      publishes its cmd_vel instead of ``scan/K`` and ``cmd/K``, and declares its node's tokens;
      the world also publishes every robot's ROS 2 scan, odom and ``/tf``, subscribes their
      cmd_vel and declares the stand-in nodes' tokens; the view may follow the ROS 2 graph.
    - ``tls``: a subject also names its user's client certificate (``cert_common_names``), for
      every user or, with ``tls_users``, for those only (the site routers: :func:`enable_site_tls`).

    Every publisher is also told about matching subscriptions at the kind level (egress
    ``declare_subscriber`` on ``cmd/*``, ``telemetry/*`` for agents), so declared publishers
    work. Subscribers that must see declared publishers subscribe per kind, not ``**``: see
    :data:`phalanx.roles.RECORDER`'s reads.
    """
    robots = _check_robots(robots)
    sites = check_sites(sites, robots)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    by_user: dict[str, list[str]] = {}
    certified = set(users(robots, sites) if tls_users is None else tls_users) if tls else set()
    for u in users(robots):
        r = user_rules(fleet, u, ros2)
        rules.extend(r)
        by_user[u] = [x["id"] for x in r]
        subjects.append(_subject(u, session_ids, u in certified))
        policies.append({"id": u, "rules": by_user[u], "subjects": [u]})
    for name, ids in sites.items():
        u = site_user(name)
        subjects.append(_subject(u, None, u in certified))
        policies.append({"id": u, "rules": [x for r in ids for x in by_user[agent_user(r)]], "subjects": [u]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def site_acl_rules(
    fleet: str,
    robots: list[int],
    uplink_interfaces: list[str],
    session_ids: dict[str, str] | None = None,
    ros2: dict[int, Ros2Keys] | None = None,
) -> dict[str, Any]:
    """The ``access_control`` section of a site router: the agents of ``robots`` connect to it.

    Each local agent gets its own policy (as on the hub). The uplink to the hub is matched by
    the network interface it leaves through (``uplink_interfaces``; the site listens on
    loopback only, so no local client arrives there) and may carry exactly the agents' flows,
    mirrored: the hub delivers ``scan/K`` and ``op/K`` and declares its subscriptions; the site
    forwards ``cmd/K``, ``telemetry/K``, the agents' subscriptions and liveliness tokens (with
    ``ros2``, agents on the ROS 2 port: their robots' ROS 2 scan and cmd_vel instead).
    """
    robots = _check_robots(robots)
    if not uplink_interfaces or not all(isinstance(i, str) and i for i in uplink_interfaces):
        raise InputError(
            f"uplink interfaces {uplink_interfaces!r}: name the interface the site "
            "router reaches the hub through (e.g. --uplink-interface eth0)"
        )
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    uplink: list[str] = []
    for r in robots:
        u = agent_user(r)
        own = user_rules(fleet, u, ros2)
        mirrored = [_mirror(x, "uplink") for x in own]
        rules.extend(own + mirrored)
        uplink.extend(x["id"] for x in mirrored)
        subjects.append(_subject(u, session_ids))
        policies.append({"id": u, "rules": [x["id"] for x in own], "subjects": [u]})
    subjects.append({"id": "uplink", "interfaces": list(uplink_interfaces)})
    policies.append({"id": "uplink", "rules": uplink, "subjects": ["uplink"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# --- configs --------------------------------------------------------------------------------


def rate_limits(
    fleet: str,
    robots: list[int],
    hz: float = KEY_RATE_LIMIT_HZ,
    robot_hz: float = ROBOT_KEY_RATE_LIMIT_HZ,
    ros2: dict[int, Ros2Keys] | None = None,
) -> list[dict[str, Any]]:
    """The router's ``downsampling`` section: at most ``robot_hz`` puts per second per session
    on each robot's Phalanx keys and ``hz`` on the fleet-wide ones (and, with ``ros2``, on the
    robots' ROS 2 topics). One rule per key, because Zenoh keeps one timer per rule (a wildcard
    rule would let ``op/1`` starve ``op/2``); per session, because it keeps one set of timers
    per transport."""
    f = keys.check_fleet(fleet)
    per_robot = [keys.robot_key(f, kind, r) for r in _check_robots(robots) for kind in keys.PER_ROBOT]
    ros2_keys = sorted({k for r in (ros2 or {}).values() for k in (r.scan, r.cmd_vel, r.odom, r.tf)})
    return [
        {
            "id": "key-rate-limit",
            "flows": ["ingress"],
            "messages": ["put"],
            "rules": [{"key_expr": k, "freq": float(robot_hz)} for k in per_robot]
            + [{"key_expr": k, "freq": float(hz)} for k in ros2_keys],
        }
    ]


_NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def _endpoints(value: str | list[str] | None, default: list[str]) -> list[str]:
    items = default if value is None else ([value] if isinstance(value, str) else list(value))
    if not items:
        raise InputError("a router needs at least one endpoint to listen on; pass --listen tcp/127.0.0.1:7447")
    return [check_endpoint(e) for e in items]


def router_config(
    run_dir: RunDir,
    *,
    listen: str | list[str] | None = None,
    dictionary_file: str | Path | None = None,
    site: str | None = None,
    connect: list[str] | None = None,
    uplink_interfaces: list[str] | None = None,
) -> dict[str, Any]:
    """The router's configuration as a plain, JSON-serialisable dict.

    Router mode, listening on ``listen`` (one endpoint or a list; default ``run_dir.endpoint``;
    a container may pass ``tcp/0.0.0.0:7447``), multicast scouting and gossip off, timestamping
    off (no process may use Zenoh timestamps), usrpwd authentication against the run's
    dictionary, the fleet's access-control list, per-key rate limits (:func:`rate_limits`) and a
    handshake tuned against floods of idle connections (:func:`accept_timeout_ms`,
    :data:`ACCEPT_PENDING`, :func:`max_sessions`: both from the fleet's size).
    Only keys the Python router and ``zenohd`` share.

    Several hosts: the *hub* (the world's host; ``site`` None) also admits the run's site
    routers (``run_dir.sites``) with their own users. A *site* router (``site`` = its name)
    serves the agents of its robots, ``connect``s to the hub (its endpoints) as
    ``router-<site>`` with the password of ``credentials/router-<site>.json``, and lets the
    uplink (matched by ``uplink_interfaces``) carry only those agents' flows. When that file
    carries a certificate (:func:`enable_site_tls`) the uplink is mutual TLS: ``connect`` must
    be ``tls/`` endpoints, and the hub matches the site router by its certificate too.
    """
    n = len(run_dir.robots)
    unicast = {
        "accept_timeout": accept_timeout_ms(n),
        "accept_pending": ACCEPT_PENDING,
        "max_sessions": max_sessions(n),
        "max_links": 1,
    }
    usrpwd: dict[str, Any] = {"dictionary_file": str(dictionary_file or run_dir.dictionary_file)}
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": _endpoints(listen, [run_dir.endpoint])},
        "scouting": copy.deepcopy(_NO_SCOUTING),
        "timestamping": {"enabled": {"router": False, "peer": False, "client": False}},
        "transport": {"unicast": unicast, "link": {"tx": {"lease": ROUTER_LEASE_MS}}, "auth": {"usrpwd": usrpwd}},
    }
    if site is None:
        if connect or uplink_interfaces:
            raise InputError(
                "--connect and --uplink-interface are for a site router; add --site NAME "
                f"(this run's sites: {', '.join(run_dir.sites) or 'none'})"
            )
        conf["access_control"] = acl_rules(
            run_dir.fleet,
            run_dir.robots,
            run_dir.sites,
            run_dir.session_ids(),
            tls=run_dir.tls is not None,
            tls_users=run_dir.tls_users,
            ros2=run_dir.ros2,
        )
        conf["downsampling"] = rate_limits(run_dir.fleet, run_dir.robots, ros2=run_dir.ros2)
        if run_dir.tls is not None:
            conf["transport"]["link"]["tls"] = {**run_dir.tls, "enable_mtls": True}
        return conf
    if site not in run_dir.sites:
        raise InputError(
            f"site router {site!r} is not part of this run (sites: {', '.join(run_dir.sites) or 'none'}); "
            "create the run directory with phalanx router --run-dir DIR --sites NAME=ID,ID"
        )
    if not connect:
        raise InputError(f"site router {site!r} needs the hub's endpoint: pass --connect tcp/<hub address>:7447")
    creds = run_dir.credentials(site_user(site))
    usrpwd.update(
        user=creds.user,
        password=creds.password,
        dictionary_file=str(dictionary_file or run_dir.site_dictionary_file(site)),
    )
    connect = [check_endpoint(e) for e in connect]
    if creds.tls is not None:
        plain = [e for e in connect if not e.startswith("tls/")]
        if plain:
            raise InputError(
                f"site router {site!r} has a certificate (a TLS run): connect to the hub over TLS, "
                f"--connect tls/<hub address>:7447, not {', '.join(plain)}"
            )
        conf["transport"]["link"]["tls"] = {**creds.tls, "enable_mtls": True}
    conf["connect"] = {"endpoints": connect, "timeout_ms": -1, "exit_on_failure": False}
    conf["access_control"] = site_acl_rules(
        run_dir.fleet,
        run_dir.sites[site],
        list(uplink_interfaces or []),
        run_dir.session_ids(site),
        ros2=run_dir.ros2,
    )
    conf["downsampling"] = rate_limits(run_dir.fleet, run_dir.sites[site], ros2=run_dir.ros2)
    return conf


def router_config_json5(run_dir: RunDir, **overrides: Any) -> str:
    """The router configuration as json5 text (strict JSON, which is valid json5).

    This is what ``phalanx router --print-config`` prints; ``zenohd -c FILE`` reads it.
    ``overrides`` are passed to :func:`router_config`.
    """
    return json.dumps(router_config(run_dir, **overrides), indent=2) + "\n"


def _config(data: dict[str, Any]) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(data))


def client_config_dict(
    credentials: Credentials, endpoint: str | None = None, connect_timeout_ms: int = 0
) -> dict[str, Any]:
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
    if credentials.session_id is not None:
        data["id"] = credentials.session_id  # the one session the router's ACL grants this user's rules
    if credentials.tls is not None:
        data["transport"]["link"]["tls"] = {**credentials.tls, "enable_mtls": True}
    if connect_timeout_ms:
        if connect_timeout_ms < 0:
            raise InputError(f"connect timeout {connect_timeout_ms} ms must be >= 0")
        data["connect"]["timeout_ms"] = int(connect_timeout_ms)
    return data


def client_config(
    run_dir: RunDir,
    user: str,
    credentials_file: str | Path | None = None,
    *,
    endpoint: str | None = None,
    connect_timeout_ms: int = 0,
) -> zenoh.Config:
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


def client_config_from_credentials(
    credentials_file: str | Path, endpoint: str | None = None, connect_timeout_ms: int = 0
) -> zenoh.Config:
    """A client configuration from a credentials file alone (what a process shell is given).

    ``endpoint`` overrides the router endpoint written in the file (e.g. inside a container).
    """
    return _config(client_config_dict(load_credentials(credentials_file), endpoint, connect_timeout_ms))


def open_session(
    run_dir_or_config: RunDir | zenoh.Config | str | Path, user: str | None = None, **kwargs: Any
) -> zenoh.Session:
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


def open_client(
    credentials_file: str | Path, endpoint: str | None = None, connect_timeout_ms: int = 0
) -> zenoh.Session:
    """Open a client session from a credentials file path (and an optional endpoint override).

    The entry point every process shell uses: ``with open_client(args.credentials) as s:``.
    The session declares its liveliness token ``alive/<user>/<zid>`` (:func:`declare_alive`),
    so the router sees every live session of every user, a second one of an agent included.
    """
    creds = load_credentials(credentials_file)
    session = zenoh.open(_config(client_config_dict(creds, endpoint, connect_timeout_ms)))
    declare_alive(session, creds.fleet, creds.user)
    return session


def declare_alive(session: zenoh.Session, fleet: str, user: str) -> zenoh.LivelinessToken:
    """Declare ``session``'s liveliness token ``phalanx/<fleet>/alive/<user>/<zid>``.

    The token lives as long as the session (Zenoh drops it when the session closes or its
    lease lapses). The ACL lets a user declare tokens under its own name only, so a token
    names the credentials the session logged in with.
    """
    token = session.liveliness().declare_token(keys.alive(fleet, user, str(session.info.zid())))
    _TOKENS[:] = [(s, t) for s, t in _TOKENS if not s.is_closed()]
    _TOKENS.append((session, token))
    return token


_TOKENS: list[tuple[zenoh.Session, zenoh.LivelinessToken]] = []
"""Tokens of open sessions: a token that Python drops is undeclared at once (measured)."""
