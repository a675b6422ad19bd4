"""Keyboard teleop in a terminal, standing in for the paper's joystick.

Keys: arrows or w/a/s/d change the translation velocity [m/s; shape frame] (up/w +y,
down/s -y, right/d +x, left/a -x) by ``translate_step`` per press; q/e rotate counter-clockwise
/ clockwise by ``rotate_step_deg`` per press; +/- scale the formation up / down by
``scale_step`` over ``scale_over_s`` (longer if the scale rate limit needs it, and never out of
``[min_scale, max_scale]``); space stops translating and rotating; x (or Ctrl-C, Ctrl-D, or the
end of input) quits, and quitting stops the formation: a joystick let go leaves nothing moving.
Every motion a key makes is cut down to the fleet's :class:`~phalanx.core.limits.Limits`
(:func:`~phalanx.operator.commands.clamped`): speed and turn rate stop at the limits.

:class:`Teleop` maps keys to shape motions and does no I/O; :func:`parse_keys` turns a byte
stream (escape sequences included) into key names; :func:`run_terminal` reads the terminal in
raw mode. Tests feed keys to the first two directly.
"""

from __future__ import annotations

import math
import os
import select
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TextIO

from phalanx.core.limits import Limits
from phalanx.operator.commands import ShapeMotion, clamped

QUIT = "quit"

_ESCAPES = {
    b"\x1b[A": "up",
    b"\x1b[B": "down",
    b"\x1b[C": "right",
    b"\x1b[D": "left",
    b"\x1bOA": "up",
    b"\x1bOB": "down",
    b"\x1bOC": "right",
    b"\x1bOD": "left",
}
_ALIASES = {
    "w": "up",
    "s": "down",
    "d": "right",
    "a": "left",
    " ": "space",
    "=": "+",
    "_": "-",
    "\x03": "x",
    "\x04": "x",
    "X": "x",
}


def parse_keys(data: Iterable[bytes]) -> Iterator[str]:
    """Key names from raw terminal bytes (chunks of any size): ``up``, ``q``, ``space``, ..."""
    buf = b""
    for chunk in data:
        buf += chunk
        while buf:
            if buf[:1] == b"\x1b":
                if len(buf) < 3:
                    break
                seq = buf[:3]
                buf = buf[3:]
                if seq in _ESCAPES:
                    yield _ESCAPES[seq]
                continue
            ch = buf[:1].decode("latin-1")
            buf = buf[1:]
            yield _ALIASES.get(ch, ch.lower())


@dataclass
class Teleop:
    """The joystick's state: the shape motion in force, changed key by key."""

    motion: ShapeMotion = ShapeMotion()
    limits: Limits = Limits()
    translate_step: float = 0.02
    rotate_step_deg: float = 2.0
    scale_step: float = 1.1
    scale_over_s: float = 2.0

    def key(self, name: str) -> ShapeMotion | str | None:
        """The new motion for key ``name``, :data:`QUIT`, or None (key ignored, nothing to send)."""
        m = self.motion
        step = self.translate_step
        moves = {"up": (0.0, step), "down": (0.0, -step), "right": (step, 0.0), "left": (-step, 0.0)}
        if name in moves:
            dx, dy = moves[name]
            new = m.translated(round(m.vx + dx, 6), round(m.vy + dy, 6))
        elif name in ("q", "e"):
            sign = 1.0 if name == "q" else -1.0
            new = m.rotated(m.omega + sign * math.radians(self.rotate_step_deg))
        elif name in ("+", "-"):
            factor = m.scale_target * (self.scale_step if name == "+" else 1.0 / self.scale_step)
            new = m.scaling(m.scale, self.limits.clip_scale(round(factor, 6)), self.scale_over_s)
        elif name == "space":
            new = m.stopped()
        elif name == "x":
            return QUIT
        else:
            return None
        new = clamped(new, self.limits)
        self.motion = new
        return new

    @property
    def moving(self) -> bool:
        m = self.motion
        return (m.vx, m.vy, m.omega) != (0.0, 0.0, 0.0)

    def feed(self, names: Iterable[str], send: Callable[[ShapeMotion], object]) -> int:
        """Apply keys in order, calling ``send`` for every change; stops at quit (or the end of
        ``names``), sending a stop first if the formation is moving. Returns sends."""
        sent = 0
        try:
            for name in names:
                out = self.key(name)
                if out == QUIT:
                    break
                if isinstance(out, ShapeMotion):  # key() returns a motion, QUIT or None
                    send(out)
                    sent += 1
        finally:
            if self.moving:
                self.motion = self.motion.stopped()
                send(self.motion)
                sent += 1
        return sent

    def line(self) -> str:
        m = self.motion
        return (
            f"vx {m.vx:+.2f} vy {m.vy:+.2f} m/s  omega {math.degrees(m.omega):+.1f} deg/s  "
            f"scale {m.scale:.2f} -> {m.scale_target:.2f}"
        )


HELP = "arrows/wasd translate, q/e rotate, +/- scale, space stop, x quit"


def run_terminal(
    teleop: Teleop, send: Callable[[ShapeMotion], object], stdin: TextIO | None = None, out: TextIO | None = None
) -> int:
    """Read keys from the terminal in raw mode until x; ``send`` each new motion."""
    stdin = stdin or sys.stdin
    out = out or sys.stderr
    fd = stdin.fileno()
    old = None
    if os.isatty(fd):
        import termios  # POSIX terminals only: imported where a terminal is used
        import tty  # POSIX terminals only

        old = termios.tcgetattr(fd)
        tty.setcbreak(fd)
    out.write(f"drive: {HELP}\r\n{teleop.line()}\r\n")
    out.flush()

    def chunks() -> Iterator[bytes]:
        while True:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if not ready:
                continue
            data = os.read(fd, 16)
            if not data:
                return
            yield data

    def send_and_show(m: ShapeMotion) -> None:
        send(m)
        out.write(teleop.line() + "\r\n")
        out.flush()

    try:
        return teleop.feed(parse_keys(chunks()), send_and_show)
    except KeyboardInterrupt:
        return 0
    finally:
        if old is not None:
            import termios  # POSIX terminals only

            termios.tcsetattr(fd, termios.TCSADRAIN, old)
