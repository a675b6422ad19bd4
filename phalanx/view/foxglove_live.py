"""``phalanx view --foxglove``: the same Foxglove channels as a recording, live over WebSocket.

``foxglove-sdk`` runs the Foxglove WebSocket server (``foxglove.start_server``); Foxglove's
desktop app connects to ``ws://127.0.0.1:<port>``. Each decoded message goes through
:func:`phalanx.recording.foxglove.convert` (the recording's conversions, once) and out on a typed
channel per topic, stamped with the view's wall clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove import channels as fgc
from foxglove import messages as fg

from phalanx.errors import InputError
from phalanx.recording.foxglove import FoxgloveState, convert

log = logging.getLogger("phalanx.view")

_CHANNELS: dict[type, Any] = {
    fg.FrameTransforms: fgc.FrameTransformsChannel,
    fg.PosesInFrame: fgc.PosesInFrameChannel,
    fg.SceneUpdate: fgc.SceneUpdateChannel,
    fg.LaserScan: fgc.LaserScanChannel,
    fg.Log: fgc.LogChannel,
}


class FoxgloveLive:
    """A Foxglove WebSocket server on ``host:port`` fed with decoded Phalanx messages."""

    def __init__(
        self, fleet: str, host: str = "127.0.0.1", port: int = 8766, time_ns: Callable[[], int] = time.time_ns
    ):
        self.fleet = fleet
        self.time_ns = time_ns
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"phalanx {fleet}", host=host, port=port, context=self.context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise InputError(
                f"cannot start the Foxglove WebSocket server on {host}:{port} ({exc}); "
                "pass --foxglove-port with a free one"
            ) from None
        self.port = self.server.port
        self.state = FoxgloveState()
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.sent = 0
        log.info("view foxglove websocket ws://%s:%d", host, self.port)

    def receive(self, msg: object) -> None:
        now = self.time_ns()
        with self._lock:
            out = list(convert(self.state, self.fleet, msg, now))
            for topic, message in out:
                ch = self._channels.get(topic)
                if ch is None:
                    ch = _CHANNELS[type(message)](topic, context=self.context)
                    self._channels[topic] = ch
                ch.log(message, log_time=now)
                self.sent += 1

    def close(self) -> None:
        self.server.stop()
