"""The live cockpit: a :class:`ViewState` fed by a transport, plus the joystick when allowed (no I/O).

The Zenoh shell (:mod:`phalanx.runtime.view`) calls :meth:`LiveView.receive` with every
decoded message; the HTTP server asks for setups and frames and hands over the page's POSTs.
``make_link(scenario)`` builds the operator link once the world's scenario is known; without
it (no operator credentials) the page is view-only and every drive POST is refused.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from phalanx.core.limits import Limits
from phalanx.errors import InputError
from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.schema import Scenario
from phalanx.view.drive import Drive, Link
from phalanx.view.state import ViewState
from phalanx.wire.messages import OperatorCommand, RangeBearing, Scan, Telemetry, Truth, WorldMeta

VIEW_ONLY = "view only: started without --operator-credentials, so this page cannot command the fleet"


def describe_motion(m: ShapeMotion | None) -> str:
    if m is None:
        return "none heard"
    return (
        f"{m.label}: vx {m.vx:+.3f} vy {m.vy:+.3f} m/s, omega {math.degrees(m.omega):+.1f} deg/s, "
        f"scale {m.scale:.2f} -> {m.scale_target:.2f}"
    )


class LiveView:
    """Source for :class:`phalanx.view.server.ViewServer` over a live fleet."""

    def __init__(
        self,
        make_link: Callable[[Scenario], Link] | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        drive_options: dict[str, Any] | None = None,
    ):
        self.state = ViewState()
        self.clock = clock
        self._make_link = make_link
        self._drive_options = dict(drive_options or {})
        self._lock = threading.Lock()
        self.link: Link | None = None
        self.drive: Drive | None = None
        self.driver: str | None = None  # the event stream of the page whose motion is in force

    @property
    def can_drive(self) -> bool:
        return self._make_link is not None

    def receive(self, msg: object, now: float | None = None) -> None:
        """Feed one decoded message (any thread)."""
        t = self.clock() if now is None else now
        if isinstance(msg, Truth):
            self.state.on_truth(msg, t)
        elif isinstance(msg, Telemetry):
            self.state.on_telemetry(msg, t)
        elif isinstance(msg, (Scan, RangeBearing)):
            self.state.on_scan(msg, t)
        elif isinstance(msg, WorldMeta):
            self.state.on_meta(msg, t)
        elif isinstance(msg, OperatorCommand):
            self.state.on_operator(msg, t)

    def _ensure_drive(self) -> Drive | None:
        with self._lock:
            if self.drive is None and self._make_link is not None and self.state.scenario is not None:
                self.link = self._make_link(self.state.scenario)
                limits = Limits.of(self.state.scenario.limits)
                self.drive = Drive(self.link, limits, clock=self.clock, **self._drive_options)
            return self.drive

    # ------------------------------------------------------------------ Source

    def setup(self) -> dict[str, Any] | None:
        s = self.state.setup()
        if s is None:
            return None
        s["mode"] = "live"
        s["operator"] = self.can_drive
        s["operator_note"] = "" if self.can_drive else VIEW_ONLY
        if self.drive is not None:
            lim = self.drive.limits
            s["limits"] = {"max_speed": lim.max_speed_m_s, "max_omega_deg": lim.max_rotation_deg_s}
        return s

    def frame(self) -> dict[str, Any]:
        drive = self._ensure_drive()
        if drive is not None:
            drive.tick()
            cmd = dict(drive.status())
            cmd["in_force"] = describe_motion(drive.link.current())
            self.state.set_command(cmd)
        return self.state.frame(self.clock())

    def post(self, verb: str, body: dict[str, Any], client: str = "") -> dict[str, Any]:
        """A page's ``drive``, ``scale`` or ``stop``; ``client`` (its event stream) becomes the
        driver when the motion it sends moves the formation. Any open page may stop it."""
        if verb not in ("drive", "scale", "stop"):
            raise InputError(f"unknown verb {verb!r}; the page posts drive, scale or stop")
        if not self.can_drive:
            raise InputError(VIEW_ONLY)
        drive = self._ensure_drive()
        if drive is None:
            raise InputError("no world/meta heard yet: the view does not know the fleet's shape, so it cannot drive")
        if verb == "drive":
            try:
                reply = drive.stick(body.get("x", 0.0), body.get("y", 0.0), body.get("w", 0.0))
            except InputError:
                drive.release()
                raise
        elif verb == "scale":
            reply = drive.scale(body.get("dir"))
        else:
            reply = drive.release()
        if _moving(drive):
            self.driver = client
        return reply

    def tick(self) -> None:
        """Dead-man check, whether or not a page is connected; call a few times a second."""
        drive = self.drive
        if drive is not None:
            drive.tick()

    def client_gone(self, client: str) -> None:
        """A page closed its event stream: if it is the one driving, dead-man, stop the formation.
        Another page's stream closing changes nothing."""
        drive = self.drive
        if drive is not None and client == self.driver and _moving(drive):
            drive.release()


def _moving(drive: Drive) -> bool:
    m = drive.motion
    return m is not None and (m.vx, m.vy, m.omega) != (0.0, 0.0, 0.0)
