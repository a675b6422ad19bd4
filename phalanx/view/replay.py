"""``phalanx view RUN.mcap``: a recording played into the same cockpit page.

:class:`Replay` reads the file incrementally through the MCAP summary and chunk index
(:class:`phalanx.recording.stream.RecordingStream`): playing decodes only the chunks it reaches,
and a seek starts a new iterator a few seconds before the target (so the page has a world meta,
truth and telemetry at once). A file without a summary (a crashed recording) is read whole
once instead. Only Phalanx's own JSON channels are replayed; Foxglove channels are skipped.

Times are log times [s] from the first message; speed is 1x to 50x of log time.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from phalanx.errors import InputError
from phalanx.recording.stream import RecordingStream
from phalanx.view.live import LiveView
from phalanx.view.server import LOOPBACK, ViewServer, make_token
from phalanx.wire.messages import WorldMeta

log = logging.getLogger("phalanx.view")

SPEEDS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
PREROLL_S = 2.0
"""A seek starts reading this long [s of log time] before its target."""


class Replay:
    """A recording as a :class:`phalanx.view.server.Source`; :meth:`step` advances it.

    ``clock`` [s; wall] paces playing. Thread-safe: the server thread posts, a player thread
    calls :meth:`step`.
    """

    def __init__(self, path: str | Path, clock: Callable[[], float] = time.monotonic):
        self.path = Path(path)
        self.clock = clock
        self.stream = RecordingStream(self.path)
        self.indexed = self.stream.indexed
        self.start_ns, self.end_ns = self.stream.start_ns, self.stream.end_ns
        self.duration = (self.end_ns - self.start_ns) / 1e9
        self.live = LiveView(None, clock=self._log_clock)
        self._lock = threading.Lock()
        self.t = 0.0
        self.speed = 1.0
        self.playing = False
        self.ended = False
        self._wall0 = clock()
        self._t0 = 0.0
        self._pending: tuple[int, object] | None = None
        self._iter = self._messages(0.0)
        self.delivered = 0

    def _log_clock(self) -> float:
        return self.t

    def _messages(self, from_t: float) -> Iterator[tuple[int, object]]:
        return self.stream.messages(self.start_ns + int(max(from_t, 0.0) * 1e9))

    def _first_meta(self) -> WorldMeta | None:
        for _, msg in self._messages(0.0):
            if isinstance(msg, WorldMeta):
                return msg
        return None

    def open(self) -> Replay:
        meta = self._first_meta()
        if meta is None:
            raise InputError(
                f"{self.path} has no world/meta message, so the fleet's shape is unknown; record with the world running"
            )
        self.live.receive(meta, 0.0)
        with self._lock:
            self._deliver_until(0.0)
        return self

    def _deliver_until(self, t: float) -> None:
        limit = self.start_ns + int(t * 1e9)
        while True:
            if self._pending is None:
                self._pending = next(self._iter, None)
                if self._pending is None:
                    self.ended = True
                    self.playing = False
                    self.t = self.duration
                    return
            log_ns, msg = self._pending
            if log_ns > limit:
                return
            self._pending = None
            self.t = (log_ns - self.start_ns) / 1e9
            self.live.receive(msg)
            self.delivered += 1

    def step(self) -> None:
        """Deliver everything up to the playing time now."""
        with self._lock:
            self.step_unlocked()

    def _restart_clock(self) -> None:
        self._wall0 = self.clock()
        self._t0 = self.t

    def seek(self, t: float) -> None:
        with self._lock:
            t = min(max(float(t), 0.0), self.duration)
            self.live.state.reset()
            self._iter = self._messages(t - PREROLL_S)
            self._pending = None
            self.ended = False
            self._deliver_until(t)
            self.t = t
            self._restart_clock()

    # ------------------------------------------------------------------ Source

    def setup(self) -> dict[str, Any] | None:
        s = self.live.setup()
        if s is not None:
            s.update(mode="replay", operator=False, operator_note="replay of a recording", file=self.path.name)
        return s

    def frame(self) -> dict[str, Any]:
        with self._lock:
            self.live.state.replay = {
                "t": round(self.t, 3),
                "duration": round(self.duration, 3),
                "speed": self.speed,
                "playing": self.playing,
                "ended": self.ended,
                "file": self.path.name,
            }
            return self.live.state.frame(self.t)

    def post(self, verb: str, body: dict[str, Any], client: str = "") -> dict[str, Any]:
        if verb != "replay":
            raise InputError(f"{verb!r}: a replay cannot command a fleet; it takes replay actions only")
        action = body.get("action")
        if action in ("play", "pause", "toggle"):
            with self._lock:
                play = (not self.playing) if action == "toggle" else action == "play"
                if play and self.ended:
                    self.ended = False
                    self.t = 0.0
                    self.live.state.reset()
                    self._iter = self._messages(0.0)
                    self._pending = None
                self.playing = play
                self._restart_clock()
        elif action == "speed":
            value = body.get("value")
            if value not in SPEEDS:
                raise InputError(f"replay speed {value!r}: choose one of {', '.join(f'{s:g}' for s in SPEEDS)}")
            with self._lock:
                self.step_unlocked()
                self.speed = float(value)
                self._restart_clock()
        elif action == "seek":
            value = body.get("value")
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise InputError(f"replay seek {value!r}: give a time in seconds from the start")
            self.seek(value)
        else:
            raise InputError(f"replay action {action!r}: use play, pause, toggle, speed or seek")
        return {"t": self.t, "playing": self.playing, "speed": self.speed}

    def step_unlocked(self) -> None:
        if self.playing:
            target = min(self._t0 + (self.clock() - self._wall0) * self.speed, self.duration)
            self._deliver_until(target)
            if not self.ended:
                self.t = target

    def client_gone(self, client: str) -> None:
        pass

    def close(self) -> None:
        self.stream.close()


def run_replay(
    path: Path,
    stop: threading.Event,
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    rate_hz: float = 20.0,
    on_ready: Callable[[str], None] | None = None,
    autoplay: bool = False,
) -> None:
    """Serve a replay of ``path`` until ``stop`` is set."""
    replay = Replay(path).open()
    token = None if host in LOOPBACK else make_token()
    server = ViewServer(replay, host, port, token=token, rate_hz=rate_hz).start()
    log.info("view replaying %s duration=%.1fs indexed=%s", path, replay.duration, replay.indexed)
    if on_ready is not None:
        on_ready(server.url)
    if autoplay:
        replay.post("replay", {"action": "play"})
    try:
        while not stop.wait(0.02):
            replay.step()
    finally:
        server.close()
        replay.close()
