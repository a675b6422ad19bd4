"""Phalanx's motor line protocol: velocity set-points to a base's microcontroller (no I/O).

The paper's robots ran the law on an ATMega; here the agent runs it and a microcontroller only
turns a body-frame velocity into wheel speeds. One ASCII line per message, ``\\n``-terminated,
fields separated by ``,``, ending in ``*HH``: the XOR of every character before the ``*``, as
two upper-case hex digits (NMEA's checksum). Host to controller:

==========================  =====================================================================
``V,<seq>,<vx>,<vy>,<wz>``  set-point: ``vx``, ``vy`` [mm/s; body frame], ``wz`` [mrad/s], integers
``W,<seq>,<ms>``            the watchdog: with no valid ``V`` for ``ms`` the controller stops
``S,<seq>``                 stop now (also sent when the agent shuts down)
==========================  =====================================================================

Controller to host: ``A,<seq>`` (applied), ``E,<seq>,<reason>`` (refused: ``checksum``, ``range``,
``syntax``; ``seq`` is -1 when it could not be read) and ``F,<reason>`` (a fault the controller
detected, e.g. ``watchdog`` when it stopped the wheels on its own). ``seq`` counts up from 0 on
the host and wraps at 2**31. Example: ``V,12,150,-30,0*7F``.

:class:`MotorLinkState` tells from the acknowledgements whether the link is up: ``lost`` when a
set-point went unacknowledged for ``ack_timeout_s`` or the controller reported a fault.
"""

from __future__ import annotations

from dataclasses import dataclass

from phalanx.agents.inputs import LINK_LOST, LINK_OK, LINK_WAITING

SEQ_WRAP = 1 << 31
MAX_SPEED_MM_S = 10_000
"""The largest set-point a line may carry [mm/s]; a controller refuses more with ``range``."""


def checksum(body: str) -> str:
    """The two hex digits of the XOR of ``body``'s characters."""
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return f"{x:02X}"


def line(*fields: object) -> bytes:
    """One protocol line: ``fields`` joined by ``,``, the checksum, ``\\n``."""
    body = ",".join(str(f) for f in fields)
    return f"{body}*{checksum(body)}\n".encode("ascii")


def setpoint(seq: int, vx_m_s: float, vy_m_s: float, wz_rad_s: float = 0.0) -> bytes:
    """The ``V`` line for a body-frame velocity [m/s, rad/s], rounded to mm/s and mrad/s."""
    vx, vy = round(vx_m_s * 1000.0), round(vy_m_s * 1000.0)
    if max(abs(vx), abs(vy)) > MAX_SPEED_MM_S:
        raise ValueError(f"set-point ({vx}, {vy}) mm/s is beyond the protocol's {MAX_SPEED_MM_S} mm/s")
    return line("V", seq, vx, vy, round(wz_rad_s * 1000.0))


@dataclass(frozen=True)
class Message:
    """One parsed line: ``kind`` (``V``, ``W``, ``S``, ``A``, ``E``, ``F``) and its fields."""

    kind: str
    fields: tuple[str, ...]

    @property
    def seq(self) -> int:
        """The sequence number of a ``V``/``W``/``S``/``A``/``E`` line."""
        return int(self.fields[0])


FIELD_COUNTS = {"V": 4, "W": 2, "S": 1, "A": 1, "E": 2, "F": 1}


def parse(raw: bytes) -> Message | str:
    """The message on one line (without or with its ``\\n``), or why it is not one: ``checksum``
    or ``syntax``."""
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        return "syntax"
    body, star, digits = text.rpartition("*")
    if not star or len(digits) != 2:
        return "syntax"
    if checksum(body) != digits.upper():
        return "checksum"
    kind, *fields = body.split(",")
    if FIELD_COUNTS.get(kind) != len(fields):
        return "syntax"
    if kind != "F":
        try:
            [int(f) for f in fields[: (1 if kind in "AE" else len(fields))]]
        except ValueError:
            return "syntax"
    return Message(kind, tuple(fields))


class MotorLinkState:
    """Whether the controller is there: every set-point sent must be acknowledged within
    ``ack_timeout_s`` [s; the host's clock]. ``fault`` latches until the next acknowledgement."""

    def __init__(self, ack_timeout_s: float):
        self.ack_timeout_s = ack_timeout_s
        self.oldest_unacked: float | None = None
        self.acked = 0
        self.refused: dict[str, int] = {}
        self.fault: str | None = None
        self.failed: str | None = None
        self._pending: dict[int, float] = {}

    def sent(self, seq: int, now: float) -> None:
        self._pending[seq] = now
        if self.oldest_unacked is None:
            self.oldest_unacked = now

    def received(self, msg: Message) -> None:
        if msg.kind == "A":
            seq = msg.seq
            if seq in self._pending:
                # everything sent up to this one is applied or superseded
                self._pending = {
                    s: t for s, t in self._pending.items() if (s - seq) % SEQ_WRAP < SEQ_WRAP // 2 and s != seq
                }
            self.oldest_unacked = min(self._pending.values(), default=None)
            self.acked += 1
            self.fault = None
        elif msg.kind == "E":
            reason = msg.fields[1]
            self.refused[reason] = self.refused.get(reason, 0) + 1
        elif msg.kind == "F":
            self.fault = msg.fields[0]

    def state(self, now: float) -> str:
        if self.failed is not None or self.fault is not None:
            return LINK_LOST
        if self.oldest_unacked is not None and now - self.oldest_unacked > self.ack_timeout_s:
            return LINK_LOST
        return LINK_OK if self.acked else LINK_WAITING
