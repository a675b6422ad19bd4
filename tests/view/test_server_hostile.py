"""The cockpit's HTTP server under hostile clients: real sockets against a real ViewServer.

Each test is one of the red-team findings against the cockpit: DNS rebinding (any Host header
answered), another client's closed stream stopping the formation a page drives, malformed
requests that logged tracebacks or blocked a handler thread, 300 event streams starving the
legitimate page, and the URL token written to the log.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.view.live import LiveView
from phalanx.view.server import CLIENT_HEADER, ViewServer
from tests.view.test_state import meta, truth

WAIT_S = 10.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(default_scenario_path())


class RecordingLink:
    """The joystick's link: records every motion sent, in order."""

    def __init__(self) -> None:
        self.sent: list[ShapeMotion] = []
        self.changed = threading.Condition()

    def send(self, motion: ShapeMotion) -> int:
        with self.changed:
            self.sent.append(motion)
            self.changed.notify_all()
        return len(self.sent)

    def current(self) -> ShapeMotion | None:
        return self.sent[-1] if self.sent else None

    def moving(self) -> bool:
        m = self.current()
        return m is not None and (m.vx, m.vy, m.omega) != (0.0, 0.0, 0.0)


def _live(scenario, link: RecordingLink | None = None) -> LiveView:
    live = LiveView((lambda _s: link) if link is not None else None, drive_options={"deadman_s": 3600.0})
    live.receive(meta(scenario), 0.0)
    live.receive(truth(scenario.shape_positions()), 0.0)
    return live


def _request(port: int, raw: bytes, timeout: float = WAIT_S) -> bytes:
    """Send ``raw`` on a fresh connection and return everything the server answers until it closes."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(raw)
        out = b""
        while True:
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                break
            if not chunk:
                break
            out += chunk
            if b"\r\n\r\n" in out and not out.startswith(b"HTTP/1.1 200"):
                head, _, body = out.partition(b"\r\n\r\n")
                length = [
                    int(v)
                    for k, _, v in (h.partition(b":") for h in head.split(b"\r\n"))
                    if k.lower() == b"content-length"
                ]
                if length and len(body) >= length[0]:
                    break
        return out


def _status(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/") else 0


def _get(port: int, path: str, host: str | None = None) -> bytes:
    host = host if host is not None else f"127.0.0.1:{port}"
    return _request(port, f"GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())


class Stream:
    """An open ``/events`` stream read on its own thread: its client id and the frames' ids."""

    def __init__(self, port: int, path: str = "/events"):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=WAIT_S)
        self.sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
        self.client: str | None = None
        self.frame_ids: list[int] = []
        self.status = 0
        self.seen = threading.Condition()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        buf = b""
        try:
            while True:
                chunk = self.sock.recv(65536)
                if not chunk:
                    return
                buf += chunk
                if not self.status and b"\r\n\r\n" in buf:
                    head, _, buf = buf.partition(b"\r\n\r\n")
                    self.status = _status(head)
                while b"\n\n" in buf:
                    event, _, buf = buf.partition(b"\n\n")
                    fields = dict(line.split(b": ", 1) for line in event.split(b"\n") if b": " in line)
                    with self.seen:
                        if fields.get(b"event") == b"hello":
                            self.client = json.loads(fields[b"data"])["client"]
                        elif fields.get(b"event") == b"frame" and b"id" in fields:
                            self.frame_ids.append(int(fields[b"id"]))
                        self.seen.notify_all()
        except OSError:
            return

    def wait_frames(self, n: int) -> list[int]:
        with self.seen:
            assert self.seen.wait_for(lambda: len(self.frame_ids) >= n, WAIT_S), f"only {len(self.frame_ids)} frames"
            return list(self.frame_ids)

    def wait_client(self) -> str:
        with self.seen:
            assert self.seen.wait_for(lambda: self.client is not None, WAIT_S), "no hello event with a client id"
            assert self.client is not None
            return self.client

    def close(self) -> None:
        self.sock.close()
        self._thread.join(WAIT_S)


def _post(port: int, verb: str, body: dict, client: str | None) -> tuple[int, dict]:
    data = json.dumps(body).encode()
    extra = f"{CLIENT_HEADER}: {client}\r\n" if client else ""
    answer = _request(
        port,
        (
            f"POST /api/{verb} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(data)}\r\n{extra}Connection: close\r\n\r\n"
        ).encode()
        + data,
    )
    return _status(answer), json.loads(answer.partition(b"\r\n\r\n")[2] or b"{}")


def _wait(predicate, what: str) -> None:
    done = threading.Event()
    for _ in range(int(WAIT_S / 0.01)):
        if predicate():
            return
        done.wait(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.parametrize(
    "host", ["evil.example", "evil.example:8765", "127.0.0.1.nip.io", "", "localhost.evil.example"]
)
def test_an_unknown_host_header_is_refused_on_every_path(scenario, host):
    with ViewServer(_live(scenario), "127.0.0.1", 0) as srv:
        for path in ("/", "/index.html", "/static/app.js", "/events", "/nope"):
            assert _status(_get(srv.port, path, host)) in (421, 403), (host, path)
        answer = _request(
            srv.port,
            f"POST /api/stop HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
            "Content-Length: 2\r\nConnection: close\r\n\r\n{}".encode(),
        )
        assert _status(answer) in (421, 403)
        # the positive control: the same paths with the server's own names
        for own in (f"127.0.0.1:{srv.port}", f"localhost:{srv.port}", "127.0.0.1"):
            assert _status(_get(srv.port, "/", own)) == 200
        assert _status(_get(srv.port, "/static/app.js")) == 200


def test_a_token_server_refuses_unknown_hosts_even_with_the_token(scenario):
    with ViewServer(_live(scenario), "127.0.0.1", 0, token="s3cret-token") as srv:
        assert _status(_get(srv.port, "/?token=s3cret-token", "evil.example")) in (421, 403)
        assert _status(_get(srv.port, "/?token=s3cret-token")) == 200


def test_a_closed_stream_of_another_client_does_not_stop_the_driving_page(scenario):
    link = RecordingLink()
    with ViewServer(_live(scenario, link), "127.0.0.1", 0) as srv:
        page = Stream(srv.port)
        try:
            me = page.wait_client()
            page.wait_frames(1)  # the stream is registered
            status, _ = _post(srv.port, "drive", {"x": 1, "y": 0}, me)
            assert status == 200 and link.moving()
            sent = len(link.sent)
            for _ in range(5):  # another client opens and closes the stream, again and again
                other = Stream(srv.port)
                other.wait_frames(1)
                other.close()
            _wait(lambda: srv.streams == 1, "the other streams to be gone")
            assert link.moving() and len(link.sent) == sent, "another client's closed stream stopped the formation"
            # a POST that names no open stream (or someone else's guess) changes nothing either
            assert _post(srv.port, "stop", {}, None)[0] == 403
            assert _post(srv.port, "stop", {}, "not-a-client")[0] == 403
            assert link.moving()
        finally:
            page.close()
        # the driving page's own stream closing is its dead-man: the formation stops
        _wait(lambda: not link.moving(), "the driving page's closed stream to stop the formation")


def test_an_explicit_stop_from_any_open_page_is_honoured(scenario):
    link = RecordingLink()
    with ViewServer(_live(scenario, link), "127.0.0.1", 0) as srv:
        a, b = Stream(srv.port), Stream(srv.port)
        try:
            assert _post(srv.port, "drive", {"x": 0, "y": 1}, a.wait_client())[0] == 200 and link.moving()
            assert _post(srv.port, "stop", {}, b.wait_client())[0] == 200
            assert not link.moving()
        finally:
            a.close()
            b.close()


MALFORMED = {
    "content-length-not-a-number": (b"Content-Length: abc\r\n", b"{}"),
    "content-length-negative": (b"Content-Length: -1\r\n", b"{}"),
    "content-length-two-values": (b"Content-Length: 2\r\nContent-Length: 3\r\n", b"{}"),
    "nested-json": (b"Content-Length: 4096\r\n", b"[" * 2048 + b"]" * 2048),
    "nested-json-object": (b"Content-Length: 4000\r\n", (b'{"x":' * 800 + b"1" + b"}" * 800)[:4000]),
    "not-json": (b"Content-Length: 5\r\n", b"\xff\xfe{{{"),
    "json-not-an-object": (b"Content-Length: 2\r\n", b"[]"),
    "huge-body": (b"Content-Length: 100000000\r\n", b"{}"),
    "joystick-not-a-number": (b"Content-Length: 12\r\n", b'{"x": [1e9]}'),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_malformed_post_gets_4xx_and_one_line_and_no_traceback(scenario, case, caplog, capfd):
    headers, body = MALFORMED[case]
    link = RecordingLink()
    caplog.set_level(logging.DEBUG)
    with ViewServer(_live(scenario, link), "127.0.0.1", 0) as srv:
        page = Stream(srv.port)
        try:
            client = page.wait_client()
            answer = _request(
                srv.port,
                f"POST /api/drive HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nContent-Type: application/json\r\n"
                f"{CLIENT_HEADER}: {client}\r\nConnection: close\r\n".encode()
                + headers
                + b"\r\n"
                + body,
            )
            assert _status(answer) in (400, 413), answer[:200]
            assert not link.sent
            # the server is still whole: the page's stream goes on and a good POST works
            n = len(page.wait_frames(1))
            page.wait_frames(n + 2)
            assert _post(srv.port, "drive", {"x": 0.5}, client)[0] == 200
        finally:
            page.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err
    assert not [r for r in caplog.records if r.exc_info], "a malformed request logged a traceback"


def test_a_body_shorter_than_its_length_times_out_without_blocking_the_server(scenario, capfd):
    with ViewServer(_live(scenario), "127.0.0.1", 0, request_timeout_s=0.5) as srv:
        slow = socket.create_connection(("127.0.0.1", srv.port), timeout=WAIT_S)
        try:
            slow.sendall(
                f"POST /api/drive HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nContent-Type: application/json\r\n"
                "Content-Length: 100\r\n\r\n{".encode()
            )
            assert _status(_get(srv.port, "/")) == 200  # another request is served meanwhile
            answer = slow.recv(65536)  # the server gives up on the stalled body and closes
            assert answer == b"" or _status(answer) in (400, 408), answer[:200]
        finally:
            slow.close()
    assert "Traceback" not in capfd.readouterr().err


def test_oversized_headers_are_refused(scenario, capfd):
    with ViewServer(_live(scenario), "127.0.0.1", 0) as srv:
        big = "X-Junk: " + "a" * 70000
        answer = _request(srv.port, f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n{big}\r\n\r\n".encode())
        assert _status(answer) in (400, 431)
        many = "".join(f"X-H{i}: v\r\n" for i in range(200))
        answer = _request(srv.port, f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n{many}\r\n".encode())
        assert _status(answer) in (400, 431)
        assert _status(_get(srv.port, "/")) == 200
    assert "Traceback" not in capfd.readouterr().err


class PagePacedSource:
    """A source whose next frame waits (bounded, :data:`WAIT_S`) until ``page`` has read the
    last one: the server then makes frames no faster than that page reads them, so a page that
    misses a frame was starved for :data:`WAIT_S`, not merely slower than the frame rate on a
    loaded machine (the server sends the newest frame, never a backlog, by design)."""

    def __init__(self, live: LiveView) -> None:
        self.live = live
        self.page: Stream | None = None
        self.made = 0
        self.released = False

    def setup(self):
        return self.live.setup()

    def frame(self):
        page = self.page
        if page is not None and self.made:
            with page.seen:
                page.seen.wait_for(lambda: self.released or (page.frame_ids or [0])[-1] >= self.made, WAIT_S)
        self.made += 1
        return self.live.frame()

    def post(self, verb, body, client):
        return self.live.post(verb, body, client)

    def client_gone(self, client):
        self.live.client_gone(client)

    def release(self) -> None:
        page = self.page
        self.released = True
        if page is not None:
            with page.seen:
                page.seen.notify_all()


def test_event_streams_beyond_the_cap_are_refused_and_the_first_page_misses_no_frame(scenario):
    source = PagePacedSource(_live(scenario))
    with ViewServer(source, "127.0.0.1", 0, max_streams=8) as srv:
        page = source.page = Stream(srv.port)
        held: list[Stream] = []
        try:
            before = page.wait_frames(3)

            def attempt(_: int) -> Stream:
                return Stream(srv.port)

            with ThreadPoolExecutor(32) as pool:
                held = list(pool.map(attempt, range(300)))
            _wait(lambda: all(s.status for s in held), "every attempted stream to be answered")
            statuses = [s.status for s in held]
            assert statuses.count(200) == 7, "the cap is 8 streams, the page holds one"
            assert statuses.count(503) == 293
            assert srv.streams == 8
            after = page.wait_frames(len(before) + 40)
            ids = after[len(before) - 1 :]
            # every frame the server made during and after the flood reached the page, each within
            # WAIT_S of the one before (the source waits for it; a starved page times that out)
            assert ids == list(range(ids[0], ids[0] + len(ids))), f"the page missed frames under the flood: {ids}"
        finally:
            source.release()
            for s in held:
                s.close()
            page.close()
        _wait(lambda: srv.streams == 0, "the streams to be released")


def test_the_token_never_reaches_a_log(scenario, caplog):
    token = "tok-" + "z" * 20
    caplog.set_level(logging.DEBUG)
    with ViewServer(_live(scenario), "127.0.0.1", 0, token=token) as srv:
        assert _status(_get(srv.port, f"/?token={token}")) == 200
        assert _status(_get(srv.port, f"/nope?token={token}")) == 404
        assert _status(_get(srv.port, "/?token=wrong-guess")) == 403
        assert _status(_request(srv.port, f"GARBAGE /?token={token} HTTP/1.1\r\n\r\n".encode())) in (400, 501)
        page = Stream(srv.port, f"/events?token={token}")
        page.wait_frames(1)
        page.close()
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "view serving" in text and srv.url.split("?")[0] in text  # the positive control: it logs the URL
    assert token not in text
