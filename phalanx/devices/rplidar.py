"""The RPLIDAR A1/A2 serial protocol, as bytes in and numpy out (no I/O).

Slamtec's interface protocol (the A1/A2 "standard" scan):

- A request is ``0xA5 <command>``, or ``0xA5 <command> <size> <payload...> <checksum>`` where the
  checksum is the XOR of every byte before it. Commands: ``STOP`` (0x25, no answer), ``RESET``
  (0x40), ``SCAN`` (0x20), ``GET_INFO`` (0x50), ``GET_HEALTH`` (0x52) and ``SET_MOTOR_PWM`` (0xF0,
  A2 and later: a little-endian uint16 duty 0-1023; the A1's motor is switched by the serial
  adapter's DTR line instead).
- An answer starts with a 7-byte descriptor ``0xA5 0x5A <uint32 LE: length | mode << 30> <type>``;
  ``SCAN`` answers ``A5 5A 05 00 00 40 81`` and then streams 5-byte measurement nodes.
- A node: byte 0 ``quality << 2 | !S << 1 | S`` (``S`` set on the first node of a revolution),
  byte 1 ``angle_q6[6:0] << 1 | C`` (``C`` always 1), byte 2 ``angle_q6[14:7]``, bytes 3-4 the
  distance in quarter millimetres (0: no return). ``angle_q6 / 64`` is the heading [deg,
  clockwise seen from above, 0 at the sensor's mark]. The node's integrity check is those
  check bits (``S != !S``, ``C == 1``): a node that fails it is dropped and the parser slides
  one byte to find the stream again.

:class:`NodeParser` turns received bytes into nodes, :class:`RevolutionAssembler` nodes into
revolutions, and :func:`bin_revolution` a revolution into evenly spaced beams in the robot's
frame (counter-clockwise), which is what Phalanx's perception takes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

SYNC = 0xA5
DESCRIPTOR_SYNC = 0x5A
DESCRIPTOR_BYTES = 7
NODE_BYTES = 5

STOP = 0x25
RESET = 0x40
SCAN = 0x20
GET_INFO = 0x50
GET_HEALTH = 0x52
SET_MOTOR_PWM = 0xF0

SCAN_TYPE = 0x81
INFO_TYPE = 0x04
HEALTH_TYPE = 0x06
INFO_BYTES = 20
HEALTH_BYTES = 3
MAX_MOTOR_PWM = 1023
DEFAULT_MOTOR_PWM = 660
"""The duty Slamtec's own driver spins an A2 at (about 10 Hz)."""

HEALTH_STATUS = {0: "good", 1: "warning", 2: "error"}


class ProtocolError(Exception):
    """An answer that is not what the protocol says it must be."""


def request(command: int, payload: bytes = b"") -> bytes:
    """The bytes of one request; with a payload, its size and XOR checksum."""
    if not payload:
        return bytes((SYNC, command))
    body = bytes((SYNC, command, len(payload))) + payload
    checksum = 0
    for b in body:
        checksum ^= b
    return body + bytes((checksum,))


def motor_pwm_request(pwm: int) -> bytes:
    """``SET_MOTOR_PWM`` with duty ``pwm`` (0 stops, :data:`MAX_MOTOR_PWM` is full)."""
    if not 0 <= pwm <= MAX_MOTOR_PWM:
        raise ValueError(f"motor pwm {pwm} is outside 0-{MAX_MOTOR_PWM}")
    return request(SET_MOTOR_PWM, struct.pack("<H", pwm))


@dataclass(frozen=True)
class Descriptor:
    """A response descriptor: ``length`` bytes per answer, ``mode`` (0 single, 1 a stream), ``data_type``."""

    length: int
    mode: int
    data_type: int


def descriptor(length: int, mode: int, data_type: int) -> bytes:
    """The 7 bytes of a descriptor (what the device sends; the emulator in the tests uses it)."""
    return bytes((SYNC, DESCRIPTOR_SYNC)) + struct.pack("<I", length | (mode << 30)) + bytes((data_type,))


def parse_descriptor(data: bytes) -> Descriptor:
    """The descriptor in the 7 bytes ``data``; :class:`ProtocolError` if they are not one."""
    if len(data) != DESCRIPTOR_BYTES or data[0] != SYNC or data[1] != DESCRIPTOR_SYNC:
        raise ProtocolError(f"not a response descriptor: {data.hex(' ')}")
    word = struct.unpack("<I", data[2:6])[0]
    return Descriptor(word & 0x3FFF_FFFF, word >> 30, data[6])


@dataclass(frozen=True)
class DeviceInfo:
    """``GET_INFO``: model id, firmware ``major.minor``, hardware revision, serial number (hex)."""

    model: int
    firmware: str
    hardware: int
    serial_number: str


def parse_info(data: bytes) -> DeviceInfo:
    if len(data) != INFO_BYTES:
        raise ProtocolError(f"device info is {INFO_BYTES} bytes, got {len(data)}")
    return DeviceInfo(data[0], f"{data[2]}.{data[1]:02d}", data[3], data[4:].hex().upper())


@dataclass(frozen=True)
class Health:
    """``GET_HEALTH``: ``status`` good, warning or error, and the device's error code."""

    status: str
    error_code: int


def parse_health(data: bytes) -> Health:
    if len(data) != HEALTH_BYTES:
        raise ProtocolError(f"health is {HEALTH_BYTES} bytes, got {len(data)}")
    status = HEALTH_STATUS.get(data[0])
    if status is None:
        raise ProtocolError(f"health status {data[0]} is not 0, 1 or 2")
    return Health(status, struct.unpack("<H", data[1:3])[0])


@dataclass(frozen=True)
class Node:
    """One measurement: ``angle_deg`` [deg, clockwise], ``distance_mm`` [mm; 0 no return],
    ``quality`` 0-63, ``start`` the first of a revolution."""

    start: bool
    quality: int
    angle_deg: float
    distance_mm: float


def encode_node(node: Node) -> bytes:
    """The 5 bytes of ``node`` (for the emulator; the device sends these)."""
    s = 1 if node.start else 0
    angle_q6 = int(round(node.angle_deg * 64.0)) & 0x7FFF
    dist_q2 = int(round(node.distance_mm * 4.0)) & 0xFFFF
    return bytes(
        (
            (node.quality & 0x3F) << 2 | (1 - s) << 1 | s,
            (angle_q6 & 0x7F) << 1 | 1,
            angle_q6 >> 7,
        )
    ) + struct.pack("<H", dist_q2)


def _valid(b0: int, b1: int) -> bool:
    return ((b0 & 1) ^ ((b0 >> 1) & 1)) == 1 and (b1 & 1) == 1


def decode_node(data: bytes | bytearray | memoryview) -> Node:
    b0, b1, b2 = data[0], data[1], data[2]
    angle_q6 = (b1 >> 1) | (b2 << 7)
    dist_q2 = data[3] | (data[4] << 8)
    return Node(bool(b0 & 1), b0 >> 2, angle_q6 / 64.0, dist_q2 / 4.0)


@dataclass
class NodeParser:
    """Bytes of a ``SCAN`` stream in, nodes out. A node that fails its check bits is counted in
    ``bad_nodes`` and the parser slides one byte on, so a stream joined mid-node (or a corrupted
    byte) costs a few nodes, never the stream."""

    bad_nodes: int = 0
    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[Node]:
        buf = self._buffer
        buf += data
        out: list[Node] = []
        i = 0
        n = len(buf)
        while n - i >= NODE_BYTES:
            if _valid(buf[i], buf[i + 1]):
                out.append(decode_node(memoryview(buf)[i : i + NODE_BYTES]))
                i += NODE_BYTES
            else:
                self.bad_nodes += 1
                i += 1
        del buf[:i]
        return out


@dataclass(frozen=True)
class Revolution:
    """One turn of the sensor: ``angles_deg`` (k,) [deg, clockwise], ``distances_mm`` (k,)
    [mm; 0 no return], ``qualities`` (k,)."""

    angles_deg: np.ndarray
    distances_mm: np.ndarray
    qualities: np.ndarray


@dataclass
class RevolutionAssembler:
    """Nodes in, whole revolutions out: a revolution ends where the next start flag is. The
    nodes before the first start flag (a partial turn) are discarded."""

    _angles: list[float] = field(default_factory=list)
    _distances: list[float] = field(default_factory=list)
    _qualities: list[int] = field(default_factory=list)
    _started: bool = False

    def add(self, nodes: list[Node]) -> list[Revolution]:
        out: list[Revolution] = []
        for node in nodes:
            if node.start:
                if self._started and self._angles:
                    out.append(
                        Revolution(
                            np.asarray(self._angles, dtype=float),
                            np.asarray(self._distances, dtype=float),
                            np.asarray(self._qualities, dtype=np.int64),
                        )
                    )
                self._angles, self._distances, self._qualities = [], [], []
                self._started = True
            if self._started:
                self._angles.append(node.angle_deg)
                self._distances.append(node.distance_mm)
                self._qualities.append(node.quality)
        return out


def bin_revolution(rev: Revolution, beams: int, yaw_deg: float = 0.0) -> np.ndarray:
    """``rev`` as ``beams`` evenly spaced ranges (beams,) float32 [m] in the robot's frame: beam
    ``b`` points at ``b * 2 pi / beams`` [rad; counter-clockwise from the robot's forward axis].

    ``yaw_deg`` is where the sensor's 0 degree mark points [deg; counter-clockwise from forward].
    A node's bearing is ``yaw - angle`` (the sensor turns clockwise); each beam keeps the nearest
    return that falls in it; a beam with none is 0 (no return).
    """
    valid = rev.distances_mm > 0.0
    bearing = np.deg2rad(yaw_deg - rev.angles_deg[valid])
    ranges_m = rev.distances_mm[valid] / 1000.0
    inc = 2.0 * math.pi / beams
    index = np.round(np.mod(bearing, 2.0 * math.pi) / inc).astype(np.int64) % beams
    out = np.full(beams, np.inf)
    np.minimum.at(out, index, ranges_m)
    out[np.isinf(out)] = 0.0
    return out.astype(np.float32)
