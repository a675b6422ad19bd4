"""The cockpit's HTTP server: the packaged page, state pushed by Server-Sent Events, a few POSTs.

Standard library only (:mod:`http.server`, one thread per connection): the page needs one
event stream per open tab and a handful of small POSTs, which a threading server carries at
20 Hz for 16 robots with room to spare, and a robot network has no extra package to install.

Routes (every one takes ``?token=...`` and requires it when the server has a token):

- ``GET /`` the page; ``GET /static/<file>`` its script and style (from the package);
- ``GET /events`` ``text/event-stream``: ``event: setup`` (when the scenario is known or
  changes) and ``event: frame`` every ``1/rate_hz`` s, each ``data:`` one JSON object;
- ``POST /api/<verb>`` with a JSON body: handed to the controller (``drive``, ``scale``,
  ``stop`` for the joystick; ``replay`` for a replay); the reply is its JSON result.

POSTs must be ``Content-Type: application/json`` and name this server in ``Host``: a web
page from elsewhere cannot send those without a CORS preflight, which this server never grants,
so another site open in the same browser cannot drive the robots.
"""

from __future__ import annotations

import json
import logging
import secrets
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
MAX_BODY = 4096


class Source(Protocol):
    """What the server serves: the setup, frames, and the page's POSTs."""

    def setup(self) -> dict[str, Any] | None: ...

    def frame(self) -> dict[str, Any]: ...

    def post(self, verb: str, body: dict[str, Any]) -> dict[str, Any]: ...

    def client_gone(self) -> None: ...


def static_file(name: str) -> bytes | None:
    """A packaged asset of ``phalanx/view/static`` (no path components), or None."""
    if not name or "/" in name or name.startswith("."):
        return None
    f = resources.files("phalanx.view").joinpath("static", name)
    return f.read_bytes() if f.is_file() else None


class ViewServer:
    """Serves ``source`` on ``host:port`` (port 0 picks a free one) until :meth:`close`.

    ``token``: required in every URL when given; :func:`make_token` when binding beyond
    loopback (the CLI does this). ``rate_hz``: frames per second pushed to each page.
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
    ):
        if not 1.0 <= rate_hz <= 60.0:
            raise InputError(f"view rate {rate_hz!r} Hz: pick 1 to 60 frames per second (20 is smooth)")
        if host not in LOOPBACK and not token:
            raise InputError(
                f"binding the view to {host!r} (beyond loopback) needs a token; the command line makes one per run"
            )
        self.source = source
        self.token = token
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.closed = threading.Event()
        self.clients = 0
        self.frames_sent = 0
        handler = _handler_for(self)
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            raise InputError(
                f"cannot serve the view on {host}:{port} ({exc.strerror}); pass --port with a free one"
            ) from None
        self.httpd.daemon_threads = True
        self.host, self.port = self.httpd.server_address[:2]
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="phalanx-view-http", daemon=True
        )

    @property
    def url(self) -> str:
        host = str(self.host) if ":" not in str(self.host) else f"[{self.host!s}]"
        q = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{self.port}/{q}"

    def start(self) -> ViewServer:
        self._thread.start()
        log.info("view serving %s", self.url)
        return self

    def close(self) -> None:
        self.closed.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5.0)
        log.info("view stopped frames_sent=%d", self.frames_sent)

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_token() -> str:
    """A fresh per-run URL token."""
    return secrets.token_urlsafe(18)


def _handler_for(server: ViewServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        server_version = "phalanx-view"

        def log_message(self, fmt: str, *args: Any) -> None:  # quiet: one line per request is noise
            log.debug("view %s " + fmt, self.address_string(), *args)

        def _authorised(self, query: dict[str, Any]) -> bool:
            if server.token is None:
                return True
            given = query.get("token", [""])[0]
            if secrets.compare_digest(given, server.token):
                return True
            self._send(HTTPStatus.FORBIDDEN, b"this view needs the token in the URL it printed\n", "text/plain")
            return False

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
            url = urlsplit(self.path)
            query = parse_qs(url.query)
            if not self._authorised(query):
                return
            if url.path in ("/", "/index.html"):
                self._send(
                    HTTPStatus.OK,
                    static_file("index.html") or b"",
                    STATIC_TYPES[".html"],
                    {"Content-Security-Policy": "default-src 'self'; img-src 'self' data:"},
                )
            elif url.path.startswith("/static/"):
                name = url.path[len("/static/") :]
                data = static_file(name)
                ext = name[name.rfind(".") :] if "." in name else ""
                if data is None or ext not in STATIC_TYPES:
                    self._send(HTTPStatus.NOT_FOUND, b"no such file\n", "text/plain")
                else:
                    self._send(HTTPStatus.OK, data, STATIC_TYPES[ext])
            elif url.path == "/events":
                self._events()
            else:
                self._send(HTTPStatus.NOT_FOUND, b"no such page\n", "text/plain")

        def _events(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            server.clients += 1
            sent_version = None
            try:
                next_t = server.clock()
                while not server.closed.is_set():
                    setup = server.source.setup()
                    chunks = []
                    if setup is not None and setup.get("version") != sent_version:
                        sent_version = setup.get("version")
                        chunks.append(b"event: setup\ndata: " + json.dumps(setup).encode() + b"\n\n")
                    chunks.append(b"event: frame\ndata: " + json.dumps(server.source.frame()).encode() + b"\n\n")
                    self.wfile.write(b"".join(chunks))
                    self.wfile.flush()
                    server.frames_sent += 1
                    next_t += server.period
                    delay = next_t - server.clock()
                    if delay < -1.0:  # fell far behind (a suspended tab): do not burst to catch up
                        next_t = server.clock()
                    server.closed.wait(max(delay, 0.0))
            except (BrokenPipeError, ConnectionResetError, TimeoutError):
                pass
            finally:
                server.clients -= 1
                server.source.client_gone()

        def do_POST(self) -> None:  # noqa: N802
            url = urlsplit(self.path)
            if not self._authorised(parse_qs(url.query)):
                return
            host = (self.headers.get("Host") or "").rsplit(":", 1)[0].strip("[]")
            if self.headers.get_content_type() != "application/json" or (server.token is None and host not in LOOPBACK):
                self._send(HTTPStatus.FORBIDDEN, b"POST JSON to this view from its own page\n", "text/plain")
                return
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                self._send(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, b"body too large\n", "text/plain")
                return
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("not an object")
            except ValueError:
                self._send(HTTPStatus.BAD_REQUEST, b'{"error": "body is not a JSON object"}', "application/json")
                return
            if not url.path.startswith("/api/"):
                self._send(HTTPStatus.NOT_FOUND, b"no such verb\n", "text/plain")
                return
            try:
                reply = server.source.post(url.path[len("/api/") :], body)
                status = HTTPStatus.OK
            except InputError as exc:
                reply, status = {"error": str(exc)}, HTTPStatus.BAD_REQUEST
            self._send(status, json.dumps(reply).encode(), "application/json")

    return Handler
