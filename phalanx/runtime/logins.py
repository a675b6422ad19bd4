"""Who is logged in to a router, and who failed to: what the router process can observe.

Three observers run inside the router process (``phalanx router``) and log stable lines:

- :class:`SessionWatch`: the router's own transport sessions, whatever the clients declare.
  The world, the keeper, the recorder and every agent are bound to one session id (their
  credentials file carries it, the ACL grants their rules to that id only,
  :func:`phalanx.runtime.session.session_bound`), and Zenoh admits one transport per id, so a
  second session with such a file is refused at its handshake (the failed-login watch below sees it) and one with the password alone may do
  nothing. The watch names every bound session, and warns of any client session that has no
  liveliness token 1.5 s after it opened (a raw client, or a password without its session id)::

      router session user=agent-2 zid=9f3c... from 127.0.0.1:40312 (bound)
      router unidentified session zid=4d30... from 127.0.0.1:40318: no identity declared 1.5 s after opening; it gets only what the password it used allows a session without its id (nothing for the world, the keeper, the recorder or an agent)
      router session closed user=agent-2 zid=9f3c...

  The router also announces each unidentified session, while it lasts, as the liveliness token
  ``phalanx/<fleet>/alive/unidentified/<zid>`` (:data:`UNIDENTIFIED`: no user has that name), so
  every census (``phalanx up``'s status and verdict) names it without a key of its own.

- :class:`SessionCensus`: every client session declares the liveliness token
  ``phalanx/<fleet>/alive/<user>/<zid>`` (:func:`phalanx.runtime.session.open_client`), and the
  ACL lets a user declare tokens under its own name only. The census subscribes to those tokens
  (with history) and so knows every live session per user, behind site routers too. A second
  live session of an agent (or of the world) is a duplicate login::

      router login user=agent-2 session=6f1c... sessions=1
      router duplicate login user=agent-2 sessions=2 (6f1c..., a93e...): two processes hold agent-2's credentials
      router logout user=agent-2 session=a93e... sessions=1

  Other processes may use the class too (any session allowed to subscribe to the tokens).

- :class:`FailedLoginWatch`: Zenoh 1.10 reports a failed handshake (wrong password, no
  handshake before the accept timeout, a connection closed for the pending limit) only in its
  own DEBUG/TRACE logs, which the Python binding does not forward. What the router *can* see is
  the kernel's TCP table of its network namespace (``/proc/net/tcp``, ``tcp6``) and Zenoh's
  link events: a connection to a listening port that never became a Zenoh link within the
  accept timeout is a failed login. Logged at a limited rate::

      router login failed from 127.0.0.1:40312 (no session 2.5 s after connecting)
      router login failed from 127.0.0.1:40318 (closed without a session)
      router logins failed: 151 in the last 10 s, from 127.0.0.1 (151); 150 handshakes pending

  It cannot say *why* a login failed; run the router with ``RUST_LOG=zenoh_transport=debug``
  (or ``zenohd``) to see Zenoh's reasons. It polls the table (every 0.25 s), so a rejected
  handshake whose connection opens and closes between two polls can go unseen; a client that
  keeps retrying, or holds a connection open, is seen.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from phalanx.runtime.session import OPERATOR, STATUS
from phalanx.wire import keys

log = logging.getLogger("phalanx.router")

UNIDENTIFIED = keys.UNIDENTIFIED

SHARED_USERS = (OPERATOR, STATUS)
"""Users that legitimately hold several sessions (a person's operator verbs at once, up's
status beside a test's or a person's look with the same file); every other user is one process."""


class SessionCensus:
    """Live sessions per user, from the liveliness tokens of a fleet.

    ``SessionCensus(session, fleet)`` subscribes at once (history included);
    :meth:`sessions` and :meth:`duplicates` read the current state; :meth:`close` undeclares.
    Logs ``router login``, ``router logout`` and ``router duplicate login`` lines.
    """

    def __init__(self, session, fleet: str, *, logger: logging.Logger = log):
        self.fleet = keys.check_fleet(fleet)
        self._log = logger
        self._lock = threading.Lock()
        self._sessions: dict[str, set[str]] = {}
        self._sub = session.liveliness().declare_subscriber(
            keys.alive(self.fleet, "*", "*"), self._on_sample, history=True
        )

    def _on_sample(self, sample) -> None:
        try:
            _, user, zid = keys.parse_alive(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            live = self._sessions.setdefault(user, set())
            if sample.kind == zenoh.SampleKind.PUT:
                if zid in live:
                    return
                live.add(zid)
                event = "login"
            else:
                if zid not in live:
                    return
                live.discard(zid)
                event = "logout"
            count, others = len(live), sorted(live)
        if user == UNIDENTIFIED:
            return  # the router's own announcement (SessionWatch logs it)
        self._log.info("router %s user=%s session=%s sessions=%d", event, user, zid, count)
        if event == "login" and count > 1 and user not in SHARED_USERS:
            self._log.warning(
                "router duplicate login user=%s sessions=%d (%s): two processes hold %s's credentials",
                user,
                count,
                ", ".join(others),
                user,
            )

    def sessions(self) -> dict[str, list[str]]:
        """user -> the zids of its live sessions (users with none are left out)."""
        with self._lock:
            return {u: sorted(z) for u, z in sorted(self._sessions.items()) if z}

    def duplicates(self) -> dict[str, list[str]]:
        """Users other than :data:`SHARED_USERS` with more than one live session."""
        return {u: z for u, z in self.sessions().items() if len(z) > 1 and u not in SHARED_USERS and u != UNIDENTIFIED}

    def unidentified(self) -> list[str]:
        """The zids of the sessions the router announces as unidentified (see :class:`SessionWatch`)."""
        return self.sessions().get(UNIDENTIFIED, [])

    def close(self) -> None:
        self._sub.undeclare()

    def user_of(self, zid: str) -> str | None:
        """The user whose liveliness token names session ``zid``, or None."""
        with self._lock:
            for user, zids in self._sessions.items():
                if zid in zids:
                    return user
        return None


class PollThread:
    """Calls ``poll()`` every ``interval_s`` [s] on a daemon thread named ``name`` until
    :meth:`stop`; an error is logged as ``router <what> error``, never raised (an observer must
    never take the router down)."""

    def __init__(self, poll: Callable[[], None], interval_s: float, name: str, what: str):
        self._poll, self._interval_s, self._what = poll, interval_s, what
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._interval_s):
            try:
                self._poll()
            except Exception:  # noqa: BLE001 - an observer must never take the router down
                log.exception("router %s error", self._what)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class SessionWatch:
    """Every client transport session at this router, named by its bound session id or its token.

    ``SessionWatch(session, census, bound)`` listens to the router's transport events at once
    (history included); ``bound`` maps user -> session id (:meth:`RunDir.session_ids`). A client
    session that is neither bound nor named by a liveliness token ``grace_s`` after it opened is
    *unidentified*: logged once, listed by :meth:`unidentified`. :meth:`poll` runs on a daemon
    thread every ``interval_s``; :meth:`close` stops it.
    """

    def __init__(
        self,
        session,
        census: SessionCensus,
        bound: dict[str, str],
        *,
        fleet: str | None = None,
        grace_s: float = 1.5,
        interval_s: float = 0.25,
        logger: logging.Logger = log,
    ):
        self._session = session
        self._census = census
        self._user_of_id = {sid: user for user, sid in bound.items()}
        self.grace_s = grace_s
        self.interval_s = interval_s
        self._log = logger
        self._lock = threading.Lock()
        self._opened: dict[str, float] = {}
        """zid -> when its transport opened, for client sessions not yet judged."""
        self._unidentified: dict[str, str] = {}
        """zid -> remote address, for client sessions judged unidentified and still open."""
        self._fleet = census.fleet if fleet is None else keys.check_fleet(fleet)
        self._tokens: dict[str, zenoh.LivelinessToken] = {}
        self._by_user: dict[str, set[str]] = {}
        self._user_of_zid: dict[str, str] = {}
        """zid -> the router's liveliness token announcing that unidentified session."""
        self._listener = session.info.declare_transport_events_listener(self._on_transport, history=True)
        self._poller = PollThread(self.poll, interval_s, "session-watch", "session watch")

    def _link(self, zid: str) -> tuple[str, str | None]:
        """The remote address of session ``zid``'s link and its certificate's common name (TLS)."""
        for link in self._session.info.links():
            if str(link.zid) == zid:
                ep = _locator_endpoint(link.dst)
                return (f"{ep[0]}:{ep[1]}" if ep is not None else "?"), link.auth_identifier
        return "?", None

    def _on_transport(self, event) -> None:  # noqa: C901 - a session's open and close, each naming its user by id or certificate and warning on a mismatch or a second session
        zid = str(event.transport.zid)
        if str(event.transport.whatami).lower() != "client":
            return  # a site router: its own user and ACL subject
        if event.kind == zenoh.SampleKind.PUT:
            self._opened_session(zid)
        else:
            self._closed_session(zid)

    def _name(self, zid: str, addr: str, common_name: str | None) -> tuple[str | None, str]:
        """Who session ``zid`` is: its certificate's name (TLS), else its bound id's user."""
        user = self._user_of_id.get(zid)
        if common_name is None:
            return user, "bound"
        if user is not None and user != common_name:
            self._log.warning(
                "router mismatched session zid=%s from %s: %s's session id with %s's certificate; "
                "it matches no subject and may do nothing",
                zid,
                addr,
                user,
                common_name,
            )
        return common_name, "certificate"

    def _opened_session(self, zid: str) -> None:
        addr, common_name = self._link(zid)
        user, how = self._name(zid, addr, common_name)
        if user is None:  # judged in poll() once it had time to declare a token
            with self._lock:
                self._opened[zid] = time.monotonic()
            return
        with self._lock:
            live = self._by_user.setdefault(user, set())
            live.add(zid)
            self._user_of_zid[zid] = user
            count, others = len(live), sorted(live)
        self._log.info("router session user=%s zid=%s from %s (%s)", user, zid, addr, how)
        if count > 1 and user not in SHARED_USERS:
            self._log.warning(
                "router duplicate session user=%s sessions=%d (%s): two processes hold %s's %s",
                user,
                count,
                ", ".join(others),
                user,
                "certificate" if how == "certificate" else "credentials",
            )

    def _closed_session(self, zid: str) -> None:
        with self._lock:
            self._opened.pop(zid, None)
            was_unidentified = self._unidentified.pop(zid, None) is not None
            token = self._tokens.pop(zid, None)
            user = self._user_of_zid.pop(zid, None)
            if user is not None:
                self._by_user.get(user, set()).discard(zid)
        if token is not None:
            token.undeclare()
        if user is not None:
            self._log.info("router session closed user=%s zid=%s", user, zid)
        elif was_unidentified:
            self._log.info("router unidentified session closed zid=%s", zid)

    def sessions(self) -> dict[str, list[str]]:
        """user -> zids of its open sessions, as the router names them (bound id or certificate)."""
        with self._lock:
            return {u: sorted(z) for u, z in sorted(self._by_user.items()) if z}

    def poll(self, now: float | None = None) -> None:
        """Judge the client sessions open for ``grace_s`` (the thread calls this)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            due = [z for z, t in self._opened.items() if now - t >= self.grace_s]
            for z in due:
                del self._opened[z]
        for zid in due:
            if self._census.user_of(zid) is not None:
                continue
            addr = self._link(zid)[0]
            token = self._session.liveliness().declare_token(keys.alive(self._fleet, UNIDENTIFIED, zid))
            with self._lock:
                self._unidentified[zid] = addr
                self._tokens[zid] = token
            self._log.warning(
                "router unidentified session zid=%s from %s: no identity declared %.1f s after opening; it gets "
                "only what the password it used allows a session without its id "
                "(nothing for the world, the keeper, the recorder or an agent)",
                zid,
                addr,
                self.grace_s,
            )

    def unidentified(self) -> dict[str, str]:
        """zid -> remote address of the open client sessions that no bound id or token names."""
        with self._lock:
            return dict(self._unidentified)

    def close(self) -> None:
        self._poller.stop()
        self._listener.undeclare()
        with self._lock:
            tokens, self._tokens = list(self._tokens.values()), {}
        for token in tokens:
            token.undeclare()


# --------------------------------------------------------------------------- failed logins

_TCP_ESTABLISHED, _TCP_LISTEN = "01", "0A"
_CLOSED_GRACE_S = 0.5
"""A connection seen closing (TIME_WAIT, ...) without a session this long after it was first
seen never logged in (a session's link event arrives within milliseconds of its handshake)."""


def _hex_endpoint(text: str) -> tuple[str, int]:
    host, port = text.split(":")
    if len(host) == 8:
        ip = ".".join(str(int(host[i : i + 2], 16)) for i in (6, 4, 2, 0))
    else:  # IPv6 as four little-endian 32-bit words
        words = [bytes.fromhex(host[i : i + 8])[::-1].hex() for i in range(0, 32, 8)]
        full = "".join(words)
        if full.startswith("00000000000000000000ffff"):
            b = bytes.fromhex(full[24:])
            ip = ".".join(str(x) for x in b)
        else:
            ip = ":".join(full[i : i + 4] for i in range(0, 32, 4))
    return ip, int(port, 16)


def tcp_connections(ports: set[int], proc_net: Path = Path("/proc/net")) -> dict[tuple[str, int], str]:
    """Remote endpoint -> TCP state (hex, as the kernel writes it) of every connection whose
    local port is one of ``ports`` (listening sockets left out), in this network namespace."""
    out: dict[tuple[str, int], str] = {}
    for name in ("tcp", "tcp6"):
        try:
            lines = (proc_net / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) < 4 or parts[3] == _TCP_LISTEN:
                continue
            local = _hex_endpoint(parts[1])
            if local[1] in ports:
                out[_hex_endpoint(parts[2])] = parts[3]
    return out


def _locator_endpoint(locator: str) -> tuple[str, int] | None:
    """``tcp/127.0.0.1:4000`` or ``tcp/[::1]:4000`` -> ``("127.0.0.1", 4000)``."""
    _, _, addr = str(locator).partition("/")
    addr = addr.split("#", 1)[0]
    host, sep, port = addr.rpartition(":")
    if not sep or not port.isdigit():
        return None
    host = host.strip("[]")
    if host.startswith("::ffff:"):
        host = host[len("::ffff:") :]
    return host, int(port)


def _expand_v6(ip: str) -> str:
    try:
        addr = ipaddress.ip_address(ip)
    except ValueError:
        return ip
    return addr.exploded if addr.version == 6 else ip


@dataclass
class _Seen:
    first: float
    reported: bool = False


class FailedLoginWatch:
    """Failed logins at a router's listening ``ports``, seen from the TCP table and link events.

    ``watch = FailedLoginWatch(session, ports, accept_timeout_s)`` starts a daemon thread that
    polls every ``interval_s``; ``watch.failed`` counts failures, ``watch.pending()`` the
    connections still in their handshake; :meth:`close` stops it. One line per new source
    address at once, then at most one summary line per ``summary_every_s``.
    """

    def __init__(
        self,
        session,
        ports: set[int],
        accept_timeout_s: float,
        *,
        interval_s: float = 0.25,
        summary_every_s: float = 10.0,
        proc_net: Path = Path("/proc/net"),
        logger: logging.Logger = log,
    ):
        self.ports = set(ports)
        self.grace_s = accept_timeout_s + 0.5
        self.interval_s = interval_s
        self.summary_every_s = summary_every_s
        self.proc_net = proc_net
        self.failed = 0
        self._log = logger
        self._lock = threading.Lock()
        self._links: dict[tuple[str, int], float | None] = {}
        """Remote endpoints of Zenoh links -> when the link closed (None: open)."""
        self._seen: dict[tuple[str, int], _Seen] = {}
        self._sources_reported: set[str] = set()
        self._window: Counter[str] = Counter()
        self._window_start: float | None = None
        self._last_poll: float | None = None
        self._pending = 0
        self._before = {(_expand_v6(ip), port) for ip, port in tcp_connections(self.ports, proc_net)}
        """Connections that predate the router (TIME_WAIT of an earlier one): never judged."""
        self._listener = session.info.declare_link_events_listener(self._on_link, history=True)
        self._poller = PollThread(self.poll, interval_s, "failed-logins", "failed-login watch")

    def _on_link(self, event) -> None:
        ep = _locator_endpoint(event.link.dst)
        if ep is not None:
            closed = time.monotonic() if event.kind == zenoh.SampleKind.DELETE else None
            with self._lock:
                self._links[(_expand_v6(ep[0]), ep[1])] = closed

    def pending(self) -> int:
        """Connections at the TCP level that have no Zenoh session yet and are not yet judged failed."""
        with self._lock:
            return self._pending

    def poll(self, now: float | None = None) -> None:  # noqa: C901 - one pass over the TCP table counting each state and session change
        """One look at the TCP table (the thread calls this every ``interval_s``)."""
        now = time.monotonic() if now is None else now
        if self._window_start is None:
            self._window_start = now
        self._last_poll = now
        conns = tcp_connections(self.ports, self.proc_net)
        fresh: list[tuple[tuple[str, int], str]] = []
        with self._lock:
            for ep, closed in list(self._links.items()):
                if closed is not None and now - closed > 180.0:  # past TIME_WAIT: the endpoint may be reused
                    del self._links[ep]
            pending = 0
            for ep, state in conns.items():
                key = (_expand_v6(ep[0]), ep[1])
                if key in self._links or key in self._before:
                    self._seen.pop(key, None)
                    continue
                seen = self._seen.setdefault(key, _Seen(first=now))
                if seen.reported:
                    continue
                waited = now - seen.first
                if state != _TCP_ESTABLISHED and waited >= _CLOSED_GRACE_S:
                    seen.reported = True
                    fresh.append((key, "closed without a session"))
                elif waited >= self.grace_s:
                    seen.reported = True
                    fresh.append((key, f"no session {self.grace_s:.1f} s after connecting"))
                elif state == _TCP_ESTABLISHED:
                    pending += 1
            live = {(_expand_v6(ip), port) for ip, port in conns}
            self._before &= live
            for key in [k for k in self._seen if k not in live]:
                if not self._seen.pop(key).reported and key not in self._links:
                    fresh.append((key, "closed without a session"))
            self._pending = pending
        for (ip, port), why in fresh:
            self.failed += 1
            self._window[ip] += 1
            if ip not in self._sources_reported:
                self._sources_reported.add(ip)
                self._log.warning("router login failed from %s:%d (%s)", ip, port, why)
        if now - self._window_start >= self.summary_every_s:
            self._summarise(now)

    def _summarise(self, now: float) -> None:
        if self._window_start is None:
            return
        total = sum(self._window.values())
        if total:
            top = ", ".join(f"{ip} ({n})" for ip, n in self._window.most_common(3))
            self._log.warning(
                "router logins failed: %d in the last %.0f s, from %s; %d handshakes pending",
                total,
                now - self._window_start,
                top,
                self._pending,
            )
        self._window.clear()
        self._window_start = now

    def close(self) -> None:
        self._poller.stop()
        self._listener.undeclare()
        self._summarise(time.monotonic() if self._last_poll is None else self._last_poll)
