"""The cockpit's HTTP server: the packaged page, state pushed by Server-Sent Events, a few POSTs.

Standard library only (:mod:`http.server`, one thread per connection): the page needs one
event stream per open tab and a handful of small POSTs, which a threading server carries at
20 Hz for 16 robots with room to spare, and a robot network has no extra package to install.

Routes (every one takes ``?token=...`` and requires it when the server has a token):

- ``GET /`` the page; ``GET /static/<file>`` its script and style (from the package);
- ``GET /events`` ``text/event-stream``: ``event: hello`` (this stream's client id, once),
  ``event: setup`` (when the scenario is known or changes) and ``event: frame`` every
  ``1/rate_hz`` s with ``id:`` the frame's number, each ``data:`` one JSON object. One thread
  computes each frame once and every stream sends it, so more pages cost writes, not frames;
  at most ``max_streams`` streams are open at once, and one beyond that is answered 503;
- ``POST /api/<verb>`` with a JSON body: handed to the controller (``drive``, ``scale``,
  ``stop`` for the joystick; ``replay`` for a replay); the reply is its JSON result. The
  ``X-Phalanx-Client`` header must name an open stream of this server (the page's own).

Nothing is trusted: every request must name this server in ``Host`` (the loopback names, or
for a server bound beyond loopback also an IP address, this machine's name or an
``allowed_hosts`` name), else 421, so a DNS-rebinding page cannot read the stream; POSTs must
be ``Content-Type: application/json`` (a page from elsewhere cannot send that without a CORS
preflight, which this server never grants); bodies are at most ``MAX_BODY`` bytes with a
well-formed ``Content-Length``, headers as :mod:`http.server` bounds them (100 lines of at
most 64 KiB), and a connection that sends nothing for ``request_timeout_s`` is closed.
Refusals are answered 4xx, counted by reason in :attr:`ViewServer.refused` and logged one line
per reason per 10 s; no request logs a traceback, and no log line carries the token.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import secrets
import socket
import sys
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from phalanx.errors import InputError

log = logging.getLogger("phalanx.view")

LOOPBACK = ("127.0.0.1", "localhost", "::1")
STATIC_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".png": "image/png",
    ".svg": "image/svg+xml",
}
MAX_BODY = 4096  # [bytes] a POST body; the page's largest is under 100
MAX_STREAMS = 8  # open event streams at once (tabs); one beyond is answered 503
REQUEST_TIMEOUT_S = 10.0  # [s] a connection silent this long (headers, body, a stalled reader) is closed
CLIENT_HEADER = "X-Phalanx-Client"  # a POST names its page's open event stream with this header
REFUSAL_LOG_INTERVAL_S = 10.0


class Source(Protocol):
    """What the server serves: the setup, frames, and the page's POSTs.

    ``client`` is the id of the event stream of the page that posts or went away, so a source
    can tie what a page started to that page (a closed stream stops only its own driving)."""

    def setup(self) -> dict[str, Any] | None: ...

    def frame(self) -> dict[str, Any]: ...

    def post(self, verb: str, body: dict[str, Any], client: str) -> dict[str, Any]: ...

    def client_gone(self, client: str) -> None: ...


def static_file(name: str) -> bytes | None:
    """A packaged asset of ``phalanx/view/static`` (no path components), or None."""
    if not name or "/" in name or name.startswith("."):
        return None
    f = resources.files("phalanx.view").joinpath("static", name)
    return f.read_bytes() if f.is_file() else None


def host_names(bind_host: str, allowed_hosts: tuple[str, ...] = ()) -> frozenset[str]:
    """The names a request's ``Host`` may give for a server bound to ``bind_host``: the
    loopback names, plus (beyond loopback) the bound address, this machine's name and FQDN."""
    names = set(LOOPBACK) | {h.lower().rstrip(".") for h in allowed_hosts}
    if bind_host not in LOOPBACK:
        names |= {bind_host.lower(), socket.gethostname().lower(), socket.getfqdn().lower()}
    return frozenset(names)


def host_allowed(header: str | None, names: frozenset[str], any_ip: bool) -> bool:
    """Whether the ``Host`` header ``header`` names this server (``name[:port]``, ``[v6]:port``).

    ``any_ip``: an IP literal is allowed too (a server bound beyond loopback is reached by
    any of the machine's addresses; DNS rebinding needs a name, never an address)."""
    if not header:
        return False
    h = header.strip().lower()
    if h.startswith("["):
        name, sep, rest = h[1:].partition("]")
        if not sep or (rest and not (rest.startswith(":") and rest[1:].isdigit())):
            return False
    else:
        name, sep, port = h.rpartition(":")
        if not sep:
            name = h
        elif not port.isdigit() or ":" in name:
            return False
    name = name.rstrip(".")
    if name in names:
        return True
    if any_ip:
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return True
    return False


class _Refusals:
    """Refused requests counted by reason, one log line per reason per interval."""

    def __init__(self, clock: Callable[[], float]):
        self.counts: dict[str, int] = {}
        self._clock = clock
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def count(self, reason: str, peer: str, detail: str = "") -> None:
        now = self._clock()
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1
            last = self._last.get(reason)
            if last is not None and now - last < REFUSAL_LOG_INTERVAL_S:
                return
            self._last[reason] = now
        log.warning(
            "view refused reason=%s peer=%s detail=%s count=%d", reason, peer, detail[:120], self.counts[reason]
        )


class _Frames:
    """The newest frame, computed once per period by one thread while any stream is open."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.number = 0
        self.setup_version: object = None
        self.setup_chunk = b""
        self.frame_chunk = b""


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 128  # a burst of connections waits in the backlog instead of SYN retries
    refusals: _Refusals

    def handle_error(self, request: Any, client_address: Any) -> None:
        """One counted line, never the traceback socketserver prints by default."""
        exc = sys.exc_info()[1]
        self.refusals.count("connection-error", str(client_address[0]), f"{type(exc).__name__}: {exc}")


class ViewServer:
    """Serves ``source`` on ``host:port`` (port 0 picks a free one) until :meth:`close`.

    ``token``: required in every URL when given; :func:`make_token` when binding beyond
    loopback (the CLI does this). ``rate_hz``: frames per second pushed to each page.
    ``max_streams``: event streams open at once (503 beyond). ``allowed_hosts``: more names
    the ``Host`` header may give. ``request_timeout_s`` [s]: a connection idle this long is
    closed.
    """

    def __init__(
        self,
        source: Source,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        token: str | None = None,
        rate_hz: float = 20.0,
        clock: Callable[[], float] = time.monotonic,
        max_streams: int = MAX_STREAMS,
        allowed_hosts: tuple[str, ...] = (),
        request_timeout_s: float = REQUEST_TIMEOUT_S,
    ):
        if not 1.0 <= rate_hz <= 60.0:
            raise InputError(f"view rate {rate_hz!r} Hz: pick 1 to 60 frames per second (20 is smooth)")
        if host not in LOOPBACK and not token:
            raise InputError(
                f"binding the view to {host!r} (beyond loopback) needs a token; the command line makes one per run"
            )
        if max_streams < 1:
            raise InputError(f"view max_streams {max_streams!r}: allow at least 1 event stream")
        self.source = source
        self.token = token
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.max_streams = max_streams
        self.request_timeout_s = request_timeout_s
        self.host_names = host_names(host, allowed_hosts)
        self.any_ip = host not in LOOPBACK
        self.closed = threading.Event()
        self.frames_sent = 0
        self.refusals = _Refusals(clock)
        self._clients: set[str] = set()
        self._clients_lock = threading.Lock()
        self._has_clients = threading.Event()
        self._frames = _Frames()
        handler = _handler_for(self)
        try:
            self.httpd = _Server((host, port), handler)
        except OSError as exc:
            raise InputError(
                f"cannot serve the view on {host}:{port} ({exc.strerror}); pass --port with a free one"
            ) from None
        self.httpd.refusals = self.refusals
        self.host, self.port = self.httpd.server_address[:2]
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="phalanx-view-http", daemon=True
        )
        self._producer = threading.Thread(target=self._produce, name="phalanx-view-frames", daemon=True)

    @property
    def url(self) -> str:
        """The page's address, with the token when there is one (print it; never log it)."""
        q = f"?token={self.token}" if self.token else ""
        return f"{self.base_url}{q}"

    @property
    def base_url(self) -> str:
        """The page's address without the token (what the log says)."""
        host = str(self.host) if ":" not in str(self.host) else f"[{self.host!s}]"
        return f"http://{host}:{self.port}/"

    @property
    def streams(self) -> int:
        """Event streams open now."""
        with self._clients_lock:
            return len(self._clients)

    @property
    def refused(self) -> dict[str, int]:
        """Refused requests by reason (``host``, ``token``, ``body``, ``streams-full``, ...)."""
        return dict(self.refusals.counts)

    def start(self) -> ViewServer:
        self._thread.start()
        self._producer.start()
        log.info("view serving %s%s", self.base_url, " (token required)" if self.token else "")
        return self

    def close(self) -> None:
        self.closed.set()
        self._has_clients.set()
        with self._frames.cond:
            self._frames.cond.notify_all()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5.0)
        if self._producer.is_alive():
            self._producer.join(5.0)
        log.info("view stopped frames_sent=%d refused=%s", self.frames_sent, self.refused or "none")

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ streams

    def open_stream(self) -> str | None:
        """A new stream's client id, or None when ``max_streams`` are open."""
        with self._clients_lock:
            if len(self._clients) >= self.max_streams:
                return None
            client = secrets.token_urlsafe(12)
            self._clients.add(client)
            self._has_clients.set()
            return client

    def close_stream(self, client: str) -> None:
        with self._clients_lock:
            self._clients.discard(client)
            if not self._clients:
                self._has_clients.clear()
        try:
            self.source.client_gone(client)
        except Exception as exc:  # noqa: BLE001 - a source's bug must not end a stream with a traceback
            self.refusals.count("source-error", "-", f"client_gone: {type(exc).__name__}: {exc}")

    def is_stream(self, client: str) -> bool:
        """Whether ``client`` is the id of an open event stream."""
        with self._clients_lock:
            return client in self._clients

    def _produce(self) -> None:
        """Compute each frame once, while any stream is open, and wake every stream."""
        frames = self._frames
        next_t = self.clock()
        while not self.closed.is_set():
            if not self._has_clients.is_set():
                self._has_clients.wait()
                next_t = self.clock()
                continue
            try:
                setup = self.source.setup()
                frame = json.dumps(self.source.frame()).encode()
                setup_chunk = b"event: setup\ndata: " + json.dumps(setup).encode() + b"\n\n" if setup else b""
            except Exception as exc:  # noqa: BLE001 - a source's bug: counted and logged, the frames go on
                self.refusals.count("source-error", "-", f"frame: {type(exc).__name__}: {exc}")
            else:
                with frames.cond:
                    frames.number += 1
                    frames.setup_version = None if setup is None else setup.get("version")
                    frames.setup_chunk = setup_chunk
                    frames.frame_chunk = b"event: frame\nid: %d\ndata: %s\n\n" % (frames.number, frame)
                    frames.cond.notify_all()
            next_t += self.period
            delay = next_t - self.clock()
            if delay < -1.0:  # fell far behind (a suspended machine): do not burst to catch up
                next_t = self.clock()
            self.closed.wait(max(delay, 0.0))

    def next_frame(self, after: int) -> tuple[int, object, bytes, bytes] | None:
        """The newest frame numbered beyond ``after`` (waits up to a second), or None."""
        frames = self._frames
        with frames.cond:
            if not frames.cond.wait_for(lambda: frames.number > after or self.closed.is_set(), 1.0):
                return None
            if self.closed.is_set():
                return None
            return frames.number, frames.setup_version, frames.setup_chunk, frames.frame_chunk


def make_token() -> str:
    """A fresh per-run URL token."""
    return secrets.token_urlsafe(18)


def _handler_for(server: ViewServer) -> type[BaseHTTPRequestHandler]:  # noqa: C901 - the HTTP handler class with all its routes, one closure over the server
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        server_version = "phalanx-view"
        timeout = server.request_timeout_s

        def log_message(self, fmt: str, *args: Any) -> None:  # quiet, and never the token in the path
            if server.token:
                args = tuple(a.replace(server.token, "<token>") if isinstance(a, str) else a for a in args)
            log.debug("view %s " + fmt, self.address_string(), *args)

        def _refuse(self, status: int, reason: str, message: str, detail: str = "") -> None:
            server.refusals.count(reason, self.client_address[0], detail)
            self.close_connection = True
            self._send(status, json.dumps({"error": message}).encode(), "application/json", {"Connection": "close"})

        def _admitted(self) -> tuple[str, dict[str, Any]] | None:
            """The path and query of a request this server may answer, or None (refused)."""
            if not host_allowed(self.headers.get("Host"), server.host_names, server.any_ip):
                host = (self.headers.get("Host") or "")[:60]
                self._refuse(
                    HTTPStatus.MISDIRECTED_REQUEST,
                    "host",
                    f"Host {host!r} is not this view; open the address it printed",
                    f"host={host!r}",
                )
                return None
            url = urlsplit(self.path)
            query = parse_qs(url.query)
            if server.token is not None and not secrets.compare_digest(
                query.get("token", [""])[0].encode(), server.token.encode()
            ):
                self._refuse(HTTPStatus.FORBIDDEN, "token", "this view needs the token in the URL it printed")
                return None
            return url.path, query

        def _send(self, status: int, body: bytes, ctype: str, extra: dict[str, Any] | None = None) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (extra or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            admitted = self._admitted()
            if admitted is None:
                return
            path, _ = admitted
            if path in ("/", "/index.html"):
                self._send(
                    HTTPStatus.OK,
                    static_file("index.html") or b"",
                    STATIC_TYPES[".html"],
                    {"Content-Security-Policy": "default-src 'self'; img-src 'self' data:"},
                )
            elif path.startswith("/static/"):
                name = path[len("/static/") :]
                data = static_file(name)
                ext = name[name.rfind(".") :] if "." in name else ""
                if data is None or ext not in STATIC_TYPES:
                    self._send(HTTPStatus.NOT_FOUND, b"no such file\n", "text/plain")
                else:
                    self._send(HTTPStatus.OK, data, STATIC_TYPES[ext])
            elif path == "/events":
                self._events()
            else:
                self._send(HTTPStatus.NOT_FOUND, b"no such page\n", "text/plain")

        def _events(self) -> None:
            client = server.open_stream()
            if client is None:
                self._refuse(
                    HTTPStatus.SERVICE_UNAVAILABLE,
                    "streams-full",
                    f"this view already serves {server.max_streams} event streams; close another tab",
                )
                return
            try:
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-store")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                self.wfile.write(b"event: hello\ndata: " + json.dumps({"client": client}).encode() + b"\n\n")
                self.wfile.flush()
                sent_version: object = None
                number = 0
                while not server.closed.is_set():
                    got = server.next_frame(number)
                    if got is None:
                        continue
                    number, version, setup_chunk, frame_chunk = got
                    chunks = [frame_chunk]
                    if setup_chunk and version != sent_version:
                        sent_version = version
                        chunks.insert(0, setup_chunk)
                    self.wfile.write(b"".join(chunks))
                    self.wfile.flush()
                    server.frames_sent += 1
            except OSError:  # the page went away, or stopped reading for request_timeout_s
                pass
            finally:
                server.close_stream(client)

        def _body(self) -> dict[str, Any] | None:
            """The POST's JSON object, or None (refused with 400/413)."""
            lengths = self.headers.get_all("Content-Length") or []
            if len(lengths) != 1 or not lengths[0].strip().isdigit():
                self._refuse(
                    HTTPStatus.BAD_REQUEST,
                    "body",
                    "give exactly one Content-Length, a whole number of bytes",
                    f"content-length={lengths!r}"[:80],
                )
                return None
            length = int(lengths[0])
            if length > MAX_BODY:
                self._refuse(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "body", f"body of {length} bytes; at most {MAX_BODY}")
                return None
            raw = self.rfile.read(length)
            if len(raw) != length:
                self._refuse(HTTPStatus.BAD_REQUEST, "body", f"body ended after {len(raw)} of {length} bytes")
                return None
            try:
                body = json.loads(raw or b"{}")
            except (ValueError, RecursionError) as exc:
                self._refuse(HTTPStatus.BAD_REQUEST, "body", "body is not a JSON object", type(exc).__name__)
                return None
            if not isinstance(body, dict):
                self._refuse(HTTPStatus.BAD_REQUEST, "body", "body is not a JSON object", type(body).__name__)
                return None
            return body

        def do_POST(self) -> None:  # noqa: N802
            admitted = self._admitted()
            if admitted is None:
                return
            path, _ = admitted
            if self.headers.get_content_type() != "application/json":
                self._refuse(HTTPStatus.FORBIDDEN, "content-type", "POST JSON to this view from its own page")
                return
            body = self._body()
            if body is None:
                return
            if not path.startswith("/api/"):
                self._send(HTTPStatus.NOT_FOUND, b"no such verb\n", "text/plain")
                return
            client = self.headers.get(CLIENT_HEADER) or ""
            if not server.is_stream(client):
                self._refuse(
                    HTTPStatus.FORBIDDEN,
                    "client",
                    f"POST from the page: {CLIENT_HEADER} must name its open event stream",
                )
                return
            try:
                reply = server.source.post(path[len("/api/") :], body, client)
                status = HTTPStatus.OK
            except InputError as exc:
                reply, status = {"error": str(exc)}, HTTPStatus.BAD_REQUEST
            self._send(status, json.dumps(reply).encode(), "application/json")

        def _unsupported(self) -> None:
            if self._admitted() is not None:
                self._refuse(HTTPStatus.METHOD_NOT_ALLOWED, "method", f"{self.command} is not served here")

        do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_HEAD = _unsupported  # noqa: N815

    return Handler
