"""What the operator hears back from the fleet: its shape, and every robot's command in force.

:class:`FleetWatch` subscribes ``world/shape`` (the running fleet's desired shape, graph and
limits, no truth: :class:`~phalanx.wire.messages.FleetShape`) and ``telemetry/*`` (each robot's
``operator_seq`` in force, lease state and refusals). After a verb has sent a command with
``seq``, :meth:`FleetWatch.confirm` waits until every robot reports that seq in force and
otherwise says, per robot, why not:

- ``not running``: no telemetry from it (or none for ``stale_s``);
- ``dropped as malformed (<reason>)`` / ``dropped: not built for this robot (mismatch)``: its
  telemetry counts a refusal since the command was sent;
- ``did not receive it``: it runs, refused nothing, and still has another seq in force (the
  sender may not publish ``op/K``: wrong credentials, or the sample was lost).

No Zenoh here: the watch takes a transport, so it runs on the in-memory bus in tests.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from phalanx import roles
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import FleetShape, Telemetry
from phalanx.wire.transport import Transport


@dataclass(frozen=True)
class Heard:
    """A robot's newest telemetry and when it arrived [s; the operator's monotonic clock]."""

    telemetry: Telemetry
    at: float


@dataclass(frozen=True)
class Confirmation:
    """The outcome of one command: ``confirmed`` robot ids, ``missing`` robot id -> why not,
    ``clamped`` robots that took it cut down to their limits."""

    seq: int
    confirmed: list[int]
    missing: dict[int, str]
    clamped: list[int]

    @property
    def ok(self) -> bool:
        return not self.missing

    def lines(self) -> list[str]:
        """Human lines: one summary, then one per robot that did not confirm."""
        out = []
        if self.ok:
            out.append(f"confirmed seq={self.seq} by all {len(self.confirmed)} robots")
        else:
            out.append(
                f"not confirmed seq={self.seq}: {len(self.missing)} of "
                f"{len(self.missing) + len(self.confirmed)} robots did not take it"
            )
            out += [f"  robot {r}: {why}" for r, why in sorted(self.missing.items())]
        if self.clamped:
            out.append(f"  clamped to their limits by robots {', '.join(map(str, self.clamped))}")
        return out


def _reason_text(reasons: dict[str, int]) -> str:
    if set(reasons) == {"mismatch"}:
        return "dropped: not built for this robot (mismatch: another fleet's shape or ids)"
    return "dropped as malformed (" + ", ".join(f"{r} x{n}" for r, n in sorted(reasons.items())) + ")"


class FleetWatch:
    """Collects ``world/shape`` and every robot's newest ``telemetry/*`` on ``transport``.

    ``now()`` [s] only ages what was heard (default: the monotonic clock).
    """

    def __init__(self, transport: Transport, fleet: str, *, now: Callable[[], float] = time.monotonic):
        self.fleet = fleet
        self.now = now
        self._shape_decoder = decoder_for_kind("world/shape", fleet)
        self._telemetry_decoder = decoder_for_kind("telemetry", fleet)
        self._lock = threading.Lock()
        self._shape: FleetShape | None = None
        self._heard: dict[int, Heard] = {}
        roles.subscribe(
            roles.OPERATOR,
            transport,
            fleet,
            {"world/shape": self._on_shape, "telemetry": self._on_telemetry},
            elsewhere={"op"},  # the operator's keeper listens on op/*
        )

    def _on_shape(self, key: str, payload: bytes) -> None:
        msg = self._shape_decoder.decode(key, payload)
        if isinstance(msg, FleetShape):
            with self._lock:
                self._shape = msg

    def _on_telemetry(self, key: str, payload: bytes) -> None:
        msg = self._telemetry_decoder.decode(key, payload)
        if isinstance(msg, Telemetry):
            with self._lock:
                self._heard[msg.robot] = Heard(msg, self.now())

    @property
    def shape(self) -> FleetShape | None:
        with self._lock:
            return self._shape

    def heard(self) -> dict[int, Heard]:
        with self._lock:
            return dict(self._heard)

    def wait_for_shape(self, timeout_s: float, sleep: Callable[[float], None] = time.sleep) -> FleetShape | None:
        """The fleet's shape, waiting up to ``timeout_s`` [s] for the world to publish it."""
        deadline = self.now() + timeout_s
        while self.shape is None and self.now() < deadline:
            sleep(0.05)
        return self.shape

    def baseline(self) -> dict[int, dict[str, int]]:
        """Every robot's refusal counts now (what :meth:`confirm` compares against)."""
        return {r: dict(h.telemetry.operator_refused) for r, h in self.heard().items()}

    def confirm(
        self,
        seq: int,
        robots: list[int],
        baseline: dict[int, dict[str, int]],
        clamped_before: dict[int, int],
        timeout_s: float,
        *,
        stale_s: float = 1.5,
        sleep: Callable[[float], None] = time.sleep,
    ) -> Confirmation:
        """Wait up to ``timeout_s`` [s] until every robot of ``robots`` reports ``seq`` in force."""
        deadline = self.now() + timeout_s
        while True:
            heard = self.heard()
            done = [r for r in robots if r in heard and heard[r].telemetry.operator_seq == seq]
            if len(done) == len(robots) or self.now() >= deadline:
                break
            sleep(0.05)
        now = self.now()
        missing: dict[int, str] = {}
        clamped: list[int] = []
        for r in robots:
            h = heard.get(r)
            if h is not None and h.telemetry.operator_seq == seq:
                if h.telemetry.operator_clamped > clamped_before.get(r, 0):
                    clamped.append(r)
                continue
            if h is None:
                missing[r] = "not running (no telemetry heard)"
                continue
            if now - h.at > stale_s:
                missing[r] = f"not running (last heard {now - h.at:.1f} s ago)"
                continue
            before = baseline.get(r, {})
            grew = {k: v - before.get(k, 0) for k, v in h.telemetry.operator_refused.items() if v > before.get(k, 0)}
            if grew:
                missing[r] = _reason_text(grew)
            else:
                missing[r] = (
                    f"did not receive it (seq {h.telemetry.operator_seq} in force): op/{r} not delivered; "
                    "are these the operator's credentials?"
                )
        return Confirmation(seq, done, missing, clamped)

    def clamped_counts(self) -> dict[int, int]:
        return {r: h.telemetry.operator_clamped for r, h in self.heard().items()}
