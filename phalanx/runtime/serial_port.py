"""The serial port of an agent: an RPLIDAR A1/A2 and a motor controller, through pyserial.

:class:`RplidarReader` opens the LIDAR, checks its health, reads its device info, spins its motor
(DTR for the A1, ``SET_MOTOR_PWM`` for the A2) and starts the standard scan; its thread parses
the node stream (:mod:`phalanx.devices.rplidar`) and keeps the newest revolution. A device that
stops sending (a stalled stream) is ``lost`` after ``scan_timeout_s``; one that errors or
disappears (unplugged) is ``lost`` at once, and the reader keeps trying to open it again.
:class:`MotorLink` sends set-points in Phalanx's motor line protocol
(:mod:`phalanx.devices.motor_link`) and reads the acknowledgements. :class:`SerialPort` is the
agent's port (:class:`phalanx.agents.ports.AgentPort`) over both.
"""

from __future__ import annotations

import errno
import logging
import math
import threading
import time
from collections.abc import Callable

import serial

from phalanx.agents.inputs import LINK_LOST, LINK_OK, LINK_WAITING, LidarSweep
from phalanx.agents.ports import PortScan
from phalanx.clock import Clock
from phalanx.devices import motor_link, rplidar
from phalanx.scenario.port import SerialPortSpec
from phalanx.wire.messages import VelocityCommand

log = logging.getLogger("phalanx.serial")

REOPEN_INTERVAL_S = 0.5
READ_TIMEOUT_S = 0.05
ANSWER_TIMEOUT_S = 1.0


class DeviceError(Exception):
    """A device that did not answer as its protocol says (the message names the device)."""


def _read_exact(port: serial.Serial, n: int, timeout_s: float, what: str) -> bytes:
    deadline = time.monotonic() + timeout_s
    data = bytearray()
    while len(data) < n:
        if time.monotonic() > deadline:
            raise DeviceError(f"{port.port}: no {what} within {timeout_s:g} s (got {len(data)} of {n} bytes)")
        data += port.read(n - len(data))
    return bytes(data)


def _set_dtr(port: serial.Serial, level: bool) -> None:
    """Set the DTR line where the adapter has one (a USB adapter does; a pty has none: ENOTTY,
    ignored, as pyserial ignores it when it opens one)."""
    try:
        port.dtr = level
    except (OSError, serial.SerialException) as exc:
        if getattr(exc, "errno", None) not in (errno.EINVAL, errno.ENOTTY):
            raise


class RplidarReader:
    """The RPLIDAR on ``device`` at ``baud``; revolutions stamped on ``clock``."""

    def __init__(
        self,
        device: str,
        baud: int,
        clock: Clock,
        *,
        scan_timeout_s: float = 1.0,
        motor_pwm: int = rplidar.DEFAULT_MOTOR_PWM,
        opener: Callable[..., serial.Serial] = serial.Serial,
    ):
        self.device = device
        self.baud = baud
        self.clock = clock
        self.scan_timeout_s = scan_timeout_s
        self.motor_pwm = motor_pwm
        self.info: rplidar.DeviceInfo | None = None
        self.health: rplidar.Health | None = None
        self.revolutions = 0
        self.opened = 0
        self.failure: str | None = None
        self._opener = opener
        self._parser = rplidar.NodeParser()
        self._assembler = rplidar.RevolutionAssembler()
        self._lock = threading.Lock()
        self._newest: tuple[rplidar.Revolution, float, float] | None = None  # revolution, arrived, period
        self._last_arrival: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"rplidar {device}", daemon=True)

    @property
    def bad_nodes(self) -> int:
        return self._parser.bad_nodes

    def start(self) -> RplidarReader:
        self._thread.start()
        return self

    def _open(self) -> serial.Serial:
        port = self._opener(self.device, self.baud, timeout=READ_TIMEOUT_S)
        try:
            _set_dtr(port, False)  # the A1's motor runs while DTR is low
            port.write(rplidar.request(rplidar.STOP))
            time.sleep(0.01)  # the device needs 1 ms after STOP before the next request
            port.reset_input_buffer()
            self.health = self._ask(
                port, rplidar.GET_HEALTH, rplidar.HEALTH_TYPE, rplidar.HEALTH_BYTES, rplidar.parse_health
            )
            if self.health.status == "error":
                raise DeviceError(f"{self.device}: RPLIDAR reports error code {self.health.error_code}; power-cycle it")
            self.info = self._ask(port, rplidar.GET_INFO, rplidar.INFO_TYPE, rplidar.INFO_BYTES, rplidar.parse_info)
            port.write(rplidar.motor_pwm_request(self.motor_pwm))
            port.write(rplidar.request(rplidar.SCAN))
            desc = rplidar.parse_descriptor(
                _read_exact(port, rplidar.DESCRIPTOR_BYTES, ANSWER_TIMEOUT_S, "scan descriptor")
            )
            if desc.data_type != rplidar.SCAN_TYPE or desc.length != rplidar.NODE_BYTES:
                raise DeviceError(f"{self.device}: scan answered with {desc}, expected 5-byte nodes of type 0x81")
        except BaseException:
            port.close()
            raise
        return port

    def _ask(self, port: serial.Serial, command: int, data_type: int, length: int, parse):  # type: ignore[no-untyped-def]
        port.write(rplidar.request(command))
        desc = rplidar.parse_descriptor(_read_exact(port, rplidar.DESCRIPTOR_BYTES, ANSWER_TIMEOUT_S, "descriptor"))
        if desc.data_type != data_type or desc.length != length:
            raise DeviceError(f"{self.device}: command 0x{command:02X} answered with {desc}")
        return parse(_read_exact(port, length, ANSWER_TIMEOUT_S, f"answer to 0x{command:02X}"))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                port = self._open()
            except (OSError, serial.SerialException, DeviceError, rplidar.ProtocolError) as exc:
                self._fail(str(exc))
                self._stop.wait(REOPEN_INTERVAL_S)
                continue
            self.opened += 1
            self.failure = None
            log.info(
                "rplidar %s scanning model=%s firmware=%s health=%s",
                self.device,
                self.info and self.info.model,
                self.info and self.info.firmware,
                self.health and self.health.status,
            )
            try:
                self._stream(port)
            except (OSError, serial.SerialException) as exc:
                self._fail(f"{self.device}: {exc}")
            finally:
                self._close(port)
            self._parser = rplidar.NodeParser(bad_nodes=self._parser.bad_nodes)
            self._assembler = rplidar.RevolutionAssembler()

    def _fail(self, reason: str) -> None:
        if reason != self.failure:
            log.warning("rplidar lost: %s", reason)
        self.failure = reason

    def _stream(self, port: serial.Serial) -> None:
        while not self._stop.is_set():
            data = port.read(max(port.in_waiting, rplidar.NODE_BYTES))
            if not data:
                continue
            for rev in self._assembler.add(self._parser.feed(data)):
                now = self.clock.now()
                with self._lock:
                    period = 0.0 if self._last_arrival is None else now - self._last_arrival
                    self._newest = (rev, now, period)
                    self._last_arrival = now
                    self.revolutions += 1

    def _close(self, port: serial.Serial) -> None:
        try:
            port.write(rplidar.request(rplidar.STOP))
            port.write(rplidar.motor_pwm_request(0))
            _set_dtr(port, True)
        except (OSError, serial.SerialException):
            pass
        port.close()

    def take(self) -> tuple[rplidar.Revolution, float, float] | None:
        """``(revolution, arrival [s; clock], period since the previous one [s])`` or None."""
        with self._lock:
            item, self._newest = self._newest, None
        return item

    def state(self) -> str:
        if self.failure is not None:
            return LINK_LOST
        with self._lock:
            last = self._last_arrival
        if last is None:
            return LINK_WAITING
        return LINK_OK if self.clock.now() - last <= self.scan_timeout_s else LINK_LOST

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class MotorLink:
    """The motor controller on ``device`` at ``baud`` (docs/ROBOTS.md's line protocol)."""

    def __init__(
        self,
        device: str,
        baud: int,
        clock: Clock,
        *,
        watchdog_ms: int = 500,
        opener: Callable[..., serial.Serial] = serial.Serial,
    ):
        self.device = device
        self.clock = clock
        self.watchdog_ms = watchdog_ms
        self.link = motor_link.MotorLinkState(ack_timeout_s=watchdog_ms / 1000.0)
        self._opener = opener
        self._baud = baud
        self._lock = threading.Lock()
        self._seq = 0
        self._port: serial.Serial | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"motor {device}", daemon=True)

    def start(self) -> MotorLink:
        self._thread.start()
        return self

    def _write(self, kind: str, *fields: object) -> None:
        with self._lock:
            port = self._port
            seq = self._seq
            self._seq = (self._seq + 1) % motor_link.SEQ_WRAP
            if port is None:
                return
            try:
                port.write(motor_link.line(kind, seq, *fields))
            except (OSError, serial.SerialException) as exc:
                self.link.failed = f"{self.device}: {exc}"
                return
            self.link.sent(seq, self.clock.now())

    def send(self, vx_m_s: float, vy_m_s: float) -> None:
        """A set-point [m/s; body frame]; never raises (a failing link shows as ``lost``)."""
        vx, vy = round(vx_m_s * 1000.0), round(vy_m_s * 1000.0)
        limit = motor_link.MAX_SPEED_MM_S
        self._write("V", max(-limit, min(limit, vx)), max(-limit, min(limit, vy)), 0)

    def stop(self) -> None:
        self._write("S")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                port = self._opener(self.device, self._baud, timeout=READ_TIMEOUT_S)
            except (OSError, serial.SerialException) as exc:
                self._fail(f"{self.device}: {exc}")
                self._stop.wait(REOPEN_INTERVAL_S)
                continue
            with self._lock:
                self._port = port
                self.link = motor_link.MotorLinkState(ack_timeout_s=self.watchdog_ms / 1000.0)
            self._write("W", self.watchdog_ms)
            log.info("motor link %s open watchdog_ms=%d", self.device, self.watchdog_ms)
            try:
                self._read(port)
            except (OSError, serial.SerialException) as exc:
                self._fail(f"{self.device}: {exc}")
            finally:
                with self._lock:
                    self._port = None
                port.close()
            self._stop.wait(REOPEN_INTERVAL_S)

    def _fail(self, reason: str) -> None:
        if reason != self.link.failed:
            log.warning("motor link lost: %s", reason)
        self.link.failed = reason

    def _read(self, port: serial.Serial) -> None:
        while not self._stop.is_set():
            raw = port.readline()
            if not raw:
                continue
            msg = motor_link.parse(raw)
            if isinstance(msg, str):
                self.link.refused[f"reply_{msg}"] = self.link.refused.get(f"reply_{msg}", 0) + 1
                continue
            with self._lock:
                self.link.received(msg)
            if msg.kind == "F":
                log.warning("motor controller %s fault %s", self.device, msg.fields[0])

    def state(self) -> str:
        with self._lock:
            return self.link.state(self.clock.now())

    def close(self) -> None:
        self.stop()
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class SerialPort:
    """An agent's port over an RPLIDAR and a motor controller (``[port] kind = "serial"``)."""

    kind = "serial"

    def __init__(
        self, spec: SerialPortSpec, robot: int, clock: Clock, *, opener: Callable[..., serial.Serial] = serial.Serial
    ):
        self.spec = spec
        self.robot = robot
        self.dropped = 0
        self._seq = 0
        self.lidar = RplidarReader(
            spec.lidar_device, spec.lidar_baud, clock, scan_timeout_s=spec.scan_timeout_s, opener=opener
        ).start()
        self.motor = MotorLink(
            spec.motor_device, spec.motor_baud, clock, watchdog_ms=spec.motor_watchdog_ms, opener=opener
        ).start()

    def take_scan(self) -> PortScan | None:
        item = self.lidar.take()
        if item is None:
            return None
        rev, arrived, period = item
        ranges = rplidar.bin_revolution(rev, self.spec.beams, self.spec.lidar_yaw_deg)
        sweep = LidarSweep(self.robot, self._seq, 0.0, 2.0 * math.pi / self.spec.beams, period, ranges)
        self._seq += 1
        return PortScan(sweep, arrived, "lidar")

    def send(self, cmd: VelocityCommand) -> None:
        self.motor.send(cmd.vx, cmd.vy)

    def links(self) -> dict[str, str]:
        return {"lidar": self.lidar.state(), "motor": self.motor.state()}

    def close(self) -> None:
        self.motor.close()
        self.lidar.close()
