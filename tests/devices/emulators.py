"""Pseudo-terminal stand-ins for the devices of Phalanx's serial port.

:class:`RplidarEmulator` answers the RPLIDAR A1/A2 requests on the master side of a pty and
streams standard-scan nodes of a scene (circles around the sensor) at a revolution rate; it can
corrupt nodes, stall and be unplugged. :class:`MotorEmulator` is a microcontroller speaking
Phalanx's motor line protocol, with its watchdog. Both write their bytes by hand from the
protocol documents (they do not use the driver's encoders), run one thread each, and stop
(closing their fds) in :meth:`close`. ``path`` is the slave device a driver opens.
"""

from __future__ import annotations

import math
import os
import select
import struct
import threading
import time
import tty

import numpy as np

from phalanx.world.lidar import ray_circles


class _Pty:
    def __init__(self, name: str):
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._unplugged = False
        self._write_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            if not self._unplugged:
                os.write(self.master, data)

    def unplug(self) -> None:
        """The cable pulled: both ends of the pty close, so the driver's reads fail and the
        device path disappears."""
        with self._write_lock:
            if self._unplugged:
                return
            self._unplugged = True
            self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def close(self) -> None:
        self.unplug()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.01)
            data = b""
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""
            self.on_bytes(data)

    def on_bytes(self, data: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


def _xor(data: bytes) -> int:
    x = 0
    for b in data:
        x ^= b
    return x


class RplidarEmulator(_Pty):
    """An RPLIDAR A2 (model 0x28, firmware 1.29) seeing ``circles`` [(x, y, radius) m; the
    sensor's frame, x forward, y left] at ``revolution_hz``, ``nodes`` nodes a turn."""

    def __init__(self, circles, *, revolution_hz: float = 10.0, nodes: int = 720, max_range_m: float = 12.0):
        super().__init__("rplidar emulator")
        self.circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        self.revolution_hz = revolution_hz
        self.nodes = nodes
        self.max_range_m = max_range_m
        self.requests: list[int] = []
        self.bad_request_checksums = 0
        self.motor_pwm: int | None = None
        self.corrupt_every = 0
        self.stalled = False
        self.health_status = 0
        self.revolutions_sent = 0
        self._scanning = False
        self._buffer = bytearray()
        self._next_revolution = 0.0
        self._node_count = 0

    # --- what the sensor sees: node k of a turn at clockwise angle k * 360 / nodes [deg]
    def angles_deg(self) -> np.ndarray:
        return np.arange(self.nodes) * (360.0 / self.nodes)

    def distances_mm(self) -> np.ndarray:
        bearing = -np.deg2rad(self.angles_deg())  # clockwise angle -> counter-clockwise bearing
        dx, dy = np.cos(bearing), np.sin(bearing)
        best = np.full(self.nodes, np.inf)
        for cx, cy, r in self.circles:
            best = np.minimum(best, ray_circles(0.0, 0.0, dx, dy, cx, cy, r))
        best[best > self.max_range_m] = 0.0
        return np.round(best * 1000.0 * 4.0) / 4.0

    def _descriptor(self, length: int, mode: int, data_type: int) -> bytes:
        return bytes((0xA5, 0x5A)) + struct.pack("<I", length | mode << 30) + bytes((data_type,))

    def _revolution(self) -> bytes:
        out = bytearray()
        for k, (angle, dist) in enumerate(zip(self.angles_deg(), self.distances_mm())):
            start = 1 if k == 0 else 0
            quality = 47 if dist > 0 else 0
            q6 = int(round(angle * 64.0))
            q2 = int(round(dist * 4.0))
            b0 = quality << 2 | (1 - start) << 1 | start
            b1 = (q6 & 0x7F) << 1 | 1
            self._node_count += 1
            if self.corrupt_every and self._node_count % self.corrupt_every == 0:
                b1 &= 0xFE  # the check bit C cleared
            out += bytes((b0, b1, q6 >> 7)) + struct.pack("<H", q2)
        return bytes(out)

    def on_bytes(self, data: bytes) -> None:
        buf = self._buffer
        buf += data
        while len(buf) >= 2:
            if buf[0] != 0xA5:
                del buf[0]
                continue
            cmd = buf[1]
            if cmd & 0x80:  # a request with a payload: size, payload, checksum
                if len(buf) < 3 or len(buf) < 4 + buf[2]:
                    break
                size = buf[2]
                frame = bytes(buf[: 4 + size])
                del buf[: 4 + size]
                if _xor(frame[:-1]) != frame[-1]:
                    self.bad_request_checksums += 1
                    continue
                payload = frame[3:-1]
            else:
                del buf[:2]
                payload = b""
            self.requests.append(cmd)
            self._answer(cmd, payload)
        now = time.monotonic()
        if self._scanning and not self.stalled and now >= self._next_revolution:
            self._write(self._revolution())
            self.revolutions_sent += 1
            self._next_revolution = max(self._next_revolution + 1.0 / self.revolution_hz, now)

    def _answer(self, cmd: int, payload: bytes) -> None:
        if cmd == 0x25:  # STOP
            self._scanning = False
        elif cmd == 0x52:  # GET_HEALTH
            self._write(self._descriptor(3, 0, 0x06) + bytes((self.health_status, 0, 0)))
        elif cmd == 0x50:  # GET_INFO: model, firmware minor, major, hardware, serial
            self._write(self._descriptor(20, 0, 0x04) + bytes((0x28, 29, 1, 5)) + bytes(range(16)))
        elif cmd == 0x20:  # SCAN
            self._write(self._descriptor(5, 1, 0x81))
            self._scanning = True
            self._next_revolution = time.monotonic()
        elif cmd == 0xF0:  # SET_MOTOR_PWM
            self.motor_pwm = struct.unpack("<H", payload)[0]


class MotorEmulator(_Pty):
    """A base controller: applies ``V`` set-points, acknowledges, stops on its watchdog."""

    def __init__(self):
        super().__init__("motor emulator")
        self.watchdog_ms: int | None = None
        self.setpoints: list[tuple[int, int, int, int]] = []  # (seq, vx, vy, wz) as received
        self.wheels = (0, 0)  # the velocity it drives now [mm/s]
        self.watchdog_stops = 0
        self.bad_lines = 0
        self.muted = False
        self._buffer = bytearray()
        self._last_setpoint: float | None = None

    def _reply(self, body: str) -> None:
        if not self.muted:
            self._write(f"{body}*{_xor(body.encode()):02X}\n".encode())

    def on_bytes(self, data: bytes) -> None:
        self._buffer += data
        while b"\n" in self._buffer:
            raw, _, rest = bytes(self._buffer).partition(b"\n")
            self._buffer = bytearray(rest)
            self._line(raw.decode("ascii", "replace").strip())
        if (
            self.watchdog_ms is not None
            and self._last_setpoint is not None
            and time.monotonic() - self._last_setpoint > self.watchdog_ms / 1000.0
            and self.wheels != (0, 0)
        ):
            self.wheels = (0, 0)
            self.watchdog_stops += 1
            self._reply("F,watchdog")

    def _line(self, text: str) -> None:
        body, _, digits = text.rpartition("*")
        if f"{_xor(body.encode()):02X}" != digits:
            self.bad_lines += 1
            self._reply("E,-1,checksum")
            return
        kind, *fields = body.split(",")
        seq = int(fields[0])
        if kind == "V":
            vx, vy, wz = (int(f) for f in fields[1:])
            self.setpoints.append((seq, vx, vy, wz))
            self.wheels = (vx, vy)
            self._last_setpoint = time.monotonic()
        elif kind == "W":
            self.watchdog_ms = int(fields[1])
        elif kind == "S":
            self.wheels = (0, 0)
        self._reply(f"A,{seq}")


def circle_at(range_m: float, bearing_deg: float, radius_m: float) -> tuple[float, float, float]:
    """A circle of ``radius_m`` whose centre is ``range_m`` away at ``bearing_deg`` (ccw)."""
    b = math.radians(bearing_deg)
    return (range_m * math.cos(b), range_m * math.sin(b), radius_m)
