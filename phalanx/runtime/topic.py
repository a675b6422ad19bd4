"""``phalanx topic list | echo KEY | hz KEY``: a running fleet's traffic, read as the monitor.

The ``monitor`` user (:data:`phalanx.roles.MONITOR`, ``<run dir>/credentials/monitor.json``) is a
person's read-only identity: the router lets it subscribe every robot's telemetry, the operator's
commands and the fleet's shape, and nothing else (never truth, ``world/meta`` or a scan), and
publish nothing. :class:`TopicWatch` takes what arrives on a transport, decodes it with the
wire's validating decoders and keeps counts and arrival times per key; the verbs print it:

- ``list``: every key heard within ``--duration`` (default 2 s), its message type, count and rate;
- ``echo KEY``: each message on ``KEY`` as one JSON line (float32 arrays as numbers, as recorded);
- ``hz KEY``: the rate of each key ``KEY`` matches, once a second.

``KEY`` is a key expression of the fleet, full (``phalanx/paper/telemetry/2``) or short
(``telemetry/2``, ``telemetry/*``, ``op/*``, ``world/shape``); one the monitor may not read is
refused with the list of those it may.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from phalanx import roles
from phalanx.errors import InputError
from phalanx.recording.codec import encode_json
from phalanx.runtime.session import load_credentials, open_client
from phalanx.runtime.transport import ZenohTransport
from phalanx.wire import keys
from phalanx.wire.codec import any_decoder
from phalanx.wire.transport import Transport

RATE_WINDOW_S = 5.0
"""``hz`` and ``list`` measure a key's rate over its arrivals in the last this many seconds."""


def readable(fleet: str) -> list[str]:
    """The key expressions the monitor may subscribe (its role's reads)."""
    return roles.MONITOR.read_exprs(fleet)


def resolve_key(fleet: str, key: str | None) -> list[str]:
    """What to subscribe for ``key`` (None: everything the monitor may read), or an
    :class:`InputError` naming what it may read."""
    allowed = readable(fleet)
    if key is None:
        return allowed
    full = key if key.startswith(f"{keys.ROOT}/") else f"{keys.ROOT}/{keys.check_fleet(fleet)}/{key.strip('/')}"
    if not any(keys.includes(expr, full) for expr in allowed):
        short = ", ".join(e.removeprefix(f"{keys.ROOT}/{fleet}/") for e in allowed)
        raise InputError(
            f"KEY {key!r}: the monitor may read only {short} (and one robot's, e.g. telemetry/2); "
            "truth, world/meta and scans are the recorder's and the view's"
        )
    return [full]


@dataclass
class KeyStats:
    """What was heard on one key: the message type, how many, when [s; monotonic]."""

    type_name: str
    count: int = 0
    arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=1000))

    def rate_hz(self, now: float, window_s: float = RATE_WINDOW_S) -> float:
        recent = [t for t in self.arrivals if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)


class TopicWatch:
    """Decodes what ``transport`` delivers on ``key_exprs`` of ``fleet`` and keeps it per key.

    ``on_message(key, message)`` is called for each decoded message (any thread); a sample that
    does not decode is counted in ``dropped`` (the decoder logs it at a limited rate).
    """

    def __init__(
        self,
        transport: Transport,
        fleet: str,
        key_exprs: list[str],
        *,
        on_message: Callable[[str, object], None] | None = None,
        now: Callable[[], float] = time.monotonic,
    ):
        self.fleet = fleet
        self.now = now
        self.on_message = on_message
        self.dropped = 0
        self.stats: dict[str, KeyStats] = {}
        self._lock = threading.Lock()
        self._decoder = any_decoder(fleet)
        for expr in key_exprs:
            transport.subscribe(expr, self._receive)

    def _receive(self, key: str, payload: bytes) -> None:
        msg = self._decoder.decode(key, payload)
        if msg is None:
            with self._lock:
                self.dropped += 1
            return
        with self._lock:
            st = self.stats.setdefault(key, KeyStats(type(msg).__name__))
            st.count += 1
            st.arrivals.append(self.now())
        if self.on_message is not None:
            self.on_message(key, msg)

    def total(self) -> int:
        with self._lock:
            return sum(s.count for s in self.stats.values())

    def lines(self) -> list[str]:
        """``KEY  TYPE  COUNT  RATE`` per key heard, sorted by key."""
        now = self.now()
        with self._lock:
            rows = sorted(self.stats.items())
            return [f"{k}  {s.type_name}  count={s.count}  {s.rate_hz(now):.2f} Hz" for k, s in rows]

    def rate_lines(self) -> list[str]:
        """``KEY  RATE`` per key heard."""
        now = self.now()
        with self._lock:
            return [f"{k}  {s.rate_hz(now):.2f} Hz  n={s.count}" for k, s in sorted(self.stats.items())]


def message_json(msg: object) -> str:
    """One message as a JSON line, as a recording holds it (float32 arrays as numbers)."""
    return encode_json(msg).decode()  # type: ignore[arg-type]  # any_decoder returns wire messages only


def run_topic(  # noqa: C901 - the three verbs (list, echo, hz) share one session, one wait and one end condition
    verb: str,
    credentials: Path,
    stop: threading.Event,
    *,
    key: str | None = None,
    endpoint: str | None = None,
    duration_s: float | None = None,
    count: int | None = None,
    out: Callable[[str], None] = print,
    connect_timeout_ms: int = 5000,
) -> int:
    """Run ``list``, ``echo`` or ``hz`` until ``stop``, ``duration_s`` [s] or ``count`` messages;
    returns how many messages were heard."""
    if verb not in ("list", "echo", "hz"):
        raise InputError(f"topic verb {verb!r}: use list, echo KEY or hz KEY")
    if count is not None and count < 1:
        raise InputError(f"--count {count}: give at least 1 message")
    creds = load_credentials(credentials)
    if creds.user != roles.MONITOR.user:
        raise InputError(
            f"--credentials {credentials} belongs to {creds.user!r}; give the monitor's, <run dir>/credentials/monitor.json"
        )
    exprs = resolve_key(creds.fleet, key)
    if verb == "list" and duration_s is None:
        duration_s = 2.0
    heard = threading.Event()
    lock = threading.Lock()
    taken = [0]

    def on_message(k: str, msg: object) -> None:
        with lock:
            if heard.is_set():
                return
            taken[0] += 1
            if verb == "echo":
                out(message_json(msg))
            if count is not None and taken[0] >= count:
                heard.set()

    with open_client(credentials, endpoint, connect_timeout_ms) as session, ZenohTransport(session) as transport:
        watch = TopicWatch(transport, creds.fleet, exprs, on_message=on_message)
        deadline = None if duration_s is None else time.monotonic() + duration_s
        next_line = time.monotonic() + 1.0
        while not stop.is_set() and not heard.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if verb == "hz" and now >= next_line:
                for line in watch.rate_lines() or [f"(nothing yet on {', '.join(exprs)})"]:
                    out(line)
                next_line += 1.0
            stop.wait(0.05)
        if verb == "list":
            for line in watch.lines() or [f"heard nothing on {', '.join(exprs)} within {duration_s:g} s"]:
                out(line)
        return watch.total()
