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
from collections.abc import Callable
from pathlib import Path

from phalanx import roles
from phalanx.build import build_keeper
from phalanx.clock import WallClock
from phalanx.errors import InputError
from phalanx.operator.keeper import OperatorLink
from phalanx.runtime import session as runtime_session
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario.schema import Scenario
from phalanx.view.foxglove_live import FoxgloveLive
from phalanx.view.live import LiveView
from phalanx.view.server import LOOPBACK, ViewServer, make_token
from phalanx.wire import codec

log = logging.getLogger("phalanx.view")


def view_key_exprs(fleet: str, scans: bool) -> list[tuple[str, str]]:
    """``(kind, key expression)`` the view subscribes: the view role's reads
    (:data:`phalanx.roles.VIEW`), one per kind, scans only if asked for."""
    return [(use.kind, use.expr(fleet)) for use in roles.VIEW.reads if scans or use.kind != "scan"]


def _operator_link(transport: ZenohTransport, clock: WallClock) -> Callable[[Scenario], OperatorLink]:
    """``make_link(scenario)`` for the joystick: a listening keeper on ``op/*`` and its link."""

    def make_link(scenario: Scenario) -> OperatorLink:
        return build_keeper(scenario, transport, clock, period_s=None).link

    return make_link


def run_view(  # noqa: C901 - the shell's set-up and teardown in order: sessions, subscriptions, server, wait
    credentials: Path,
    stop: threading.Event,
    *,
    operator_credentials: Path | None = None,
    host: str = "127.0.0.1",
    port: int = 8765,
    endpoint: str | None = None,
    scans: bool = True,
    rate_hz: float = 20.0,
    on_ready: Callable[[str], None] | None = None,
    connect_timeout_ms: int = 10000,
    foxglove_port: int | None = None,
) -> None:
    """Serve the live cockpit until ``stop`` is set. ``on_ready(url)`` is called once serving.

    ``foxglove_port``: also serve the Foxglove channels live on ``ws://127.0.0.1:<port>``."""
    creds = runtime_session.load_credentials(credentials)
    if creds.user != runtime_session.VIEW:
        log.warning(
            "view running as user %s; the ACL gives the %s user what the view needs", creds.user, runtime_session.VIEW
        )
    if operator_credentials is not None:
        op = runtime_session.load_credentials(operator_credentials)
        if op.user != runtime_session.OPERATOR:
            raise InputError(
                f"--operator-credentials {operator_credentials} belongs to {op.user!r}; "
                "give the operator's file, <run dir>/credentials/operator.json"
            )
    token = None if host in LOOPBACK else make_token()
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(runtime_session.open_client(credentials, endpoint, connect_timeout_ms))
        transport = stack.enter_context(ZenohTransport(session))
        make_link = None
        if operator_credentials is not None:
            op_session = stack.enter_context(
                runtime_session.open_client(operator_credentials, endpoint, connect_timeout_ms)
            )
            make_link = _operator_link(stack.enter_context(ZenohTransport(op_session)), WallClock())
        live = LiveView(make_link)
        server = ViewServer(live, host, port, token=token, rate_hz=rate_hz)
        stack.callback(server.close)
        sinks: list[Callable[[object], None]] = [live.receive]
        if foxglove_port is not None:
            fox = FoxgloveLive(creds.fleet, "127.0.0.1", foxglove_port)
            stack.callback(fox.close)
            sinks.append(fox.receive)
        for kind, key in view_key_exprs(creds.fleet, scans):
            decoder = codec.decoder_for_kind(kind, creds.fleet)

            def on_sample(key: str, payload: bytes, decoder: codec.Decoder = decoder) -> None:
                msg = decoder.decode(key, payload)
                if msg is not None:
                    for sink in sinks:
                        sink(msg)

            transport.subscribe(key, on_sample)
        server.start()
        log.info(
            "view connected fleet=%s user=%s operator=%s",
            creds.fleet,
            creds.user,
            "yes" if make_link else "no (view only)",
        )
        if on_ready is not None:
            on_ready(server.url)
        while not stop.wait(0.1):
            live.tick()  # the joystick's dead-man runs even when no page is connected
