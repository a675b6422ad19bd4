"""The view process: a Zenoh shell around :mod:`phalanx.view` (``phalanx view``).

It connects as user ``view`` (the ACL lets it subscribe ``truth``, ``world/meta``,
``telemetry/*`` and ``scan/*`` and publish nothing), subscribes one key expression per kind (a
``**`` subscriber would get only each declared publisher's first sample, docs/WIRE.md), and
feeds every decoded message to a :class:`phalanx.view.live.LiveView` served over HTTP. With
``operator_credentials`` it opens a second session as ``operator``: a keeper-style listener on
``op/*`` learns the command in force and the joystick publishes on ``op/K``, exactly as
``phalanx operator`` does.

Log lines::

    view serving http://127.0.0.1:8765/
    view connected fleet=paper user=view operator=yes
    view stopped frames_sent=1234
"""

from __future__ import annotations

import contextlib
import logging
import threading
from pathlib import Path

import zenoh

from phalanx.errors import InputError
from phalanx.view.live import LiveView
from phalanx.view.server import LOOPBACK, ViewServer, make_token
from phalanx.wire import codec, keys
from phalanx.wire import session as wire_session

log = logging.getLogger("phalanx.view")


def view_key_exprs(fleet: str, scans: bool) -> list[tuple[str, str]]:
    """``(kind, key expression)`` the view subscribes: one per kind."""
    out = [("world/meta", keys.world_meta(fleet)), ("truth", keys.truth(fleet)),
           ("telemetry", keys.telemetry(fleet, "*"))]
    if scans:
        out.append(("scan", keys.scan(fleet, "*")))
    return out


class _OperatorWire:
    """The operator part: ``op/*`` into a keeper, declared publishers for ``op/K``."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._subs: list = []
        self._lock = threading.Lock()

    def make_link(self, scenario):
        from phalanx.operator.cli import CommandKeeper, OperatorLink

        robots = [r.id for r in scenario.robots]
        keeper = CommandKeeper(scenario.fleet, robots, codec.decoder_for_kind("op", scenario.fleet), codec.encode,
                               self.publish)
        self._subs.append(self.session.declare_subscriber(
            keys.op(scenario.fleet, "*"), lambda s: keeper.receive(str(s.key_expr), s.payload.to_bytes())))
        return OperatorLink(scenario, keeper, self.publish, codec.encode)

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._pubs[key] = pub
        pub.put(payload)

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(zenoh.ZError):
                s.undeclare()
        for p in self._pubs.values():
            with contextlib.suppress(zenoh.ZError):
                p.undeclare()


def run_view(credentials: Path, stop: threading.Event, *, operator_credentials: Path | None = None,
             host: str = "127.0.0.1", port: int = 8765, endpoint: str | None = None, scans: bool = True,
             rate_hz: float = 20.0, on_ready=None, connect_timeout_ms: int = 10000,
             foxglove_port: int | None = None) -> None:
    """Serve the live cockpit until ``stop`` is set. ``on_ready(url)`` is called once serving.

    ``foxglove_port``: also serve the Foxglove channels live on ``ws://127.0.0.1:<port>``."""
    creds = wire_session.load_credentials(credentials)
    if creds.user != wire_session.VIEW:
        log.warning("view running as user %s; the ACL gives the %s user what the view needs",
                    creds.user, wire_session.VIEW)
    if operator_credentials is not None:
        op = wire_session.load_credentials(operator_credentials)
        if op.user != wire_session.OPERATOR:
            raise InputError(f"--operator-credentials {operator_credentials} belongs to {op.user!r}; "
                             "give the operator's file, <run dir>/credentials/operator.json")
    token = None if host in LOOPBACK else make_token()
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(wire_session.open_client(credentials, endpoint, connect_timeout_ms))
        op_wire = None
        if operator_credentials is not None:
            op_session = stack.enter_context(wire_session.open_client(operator_credentials, endpoint, connect_timeout_ms))
            op_wire = _OperatorWire(op_session)
            stack.callback(op_wire.close)
        live = LiveView(op_wire.make_link if op_wire else None)
        server = ViewServer(live, host, port, token=token, rate_hz=rate_hz)
        stack.callback(server.close)
        sinks = [live.receive]
        if foxglove_port is not None:
            from phalanx.view.foxglove_live import FoxgloveLive

            fox = FoxgloveLive(creds.fleet, "127.0.0.1", foxglove_port)
            stack.callback(fox.close)
            sinks.append(fox.receive)
        for kind, key in view_key_exprs(creds.fleet, scans):
            decoder = codec.decoder_for_kind(kind, creds.fleet)

            def on_sample(sample, decoder=decoder):
                msg = decoder.decode_sample(sample)
                if msg is not None:
                    for sink in sinks:
                        sink(msg)

            session.declare_subscriber(key, on_sample)  # undeclared when the session closes
        server.start()
        log.info("view connected fleet=%s user=%s operator=%s", creds.fleet, creds.user,
                 "yes" if op_wire else "no (view only)")
        if on_ready is not None:
            on_ready(server.url)
        stop.wait()
