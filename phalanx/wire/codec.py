"""Encoding and validating decoding of wire messages.

One :class:`Decoder` per expected message type (or key kind), built once per process::

    scans = decoder_for_kind("scan", fleet)          # Scan | RangeBearing
    msg = scans.decode(str(sample.key_expr), sample.payload.to_bytes())
    if msg is not None:
        agent.on_scan(msg, clock.now())

``decode`` never raises: a message that is too large, does not decode to the expected type,
carries a non-finite float (scalars and float32 arrays), has a float32 array of the wrong
length, names another robot than its key, or belongs to another fleet is dropped and counted
by reason in :attr:`Decoder.stats`, and logged at a limited rate (one line per reason per
``log_interval_s``, with the number of drops suppressed since the last line)::

    dropped message reason=non_finite key=phalanx/paper/cmd/2 detail=vx=nan suppressed=0

Reasons: ``oversize``, ``bad_key``, ``wrong_fleet``, ``undecodable`` (not MessagePack),
``schema`` (MessagePack, but not the expected type or fields), ``wrong_kind`` (a valid
message on the wrong key kind), ``robot_mismatch``, ``non_finite``, ``bad_array``,
``bad_neighbors``, ``invalid`` (anything else).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Union, cast, get_args

import msgspec
import numpy as np

from phalanx.wire import keys
from phalanx.wire.messages import (
    F32,
    KIND_TYPES,
    MESSAGE_TYPES,
    Message,
    OperatorCommand,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    WorldMeta,
)

log = logging.getLogger("phalanx.wire.codec")

MAX_PAYLOAD_BYTES = 1 << 20
"""Payloads larger than this [bytes] are dropped before decoding (a 360-beam scan is ~1.5 KB)."""

LOG_INTERVAL_S = 5.0
"""At most one drop log line per reason per this many seconds."""


REASONS = (
    "oversize",
    "bad_key",
    "wrong_fleet",
    "undecodable",
    "schema",
    "wrong_kind",
    "robot_mismatch",
    "non_finite",
    "bad_array",
    "bad_neighbors",
    "invalid",
)

_ENCODER = msgspec.msgpack.Encoder()


def encode(msg: Message) -> bytes:
    """MessagePack bytes of a message (one encoder, built once)."""
    return _ENCODER.encode(msg)


class _Invalid(Exception):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


@dataclass
class DropStats:
    """Counts of dropped messages by reason; may be shared by several decoders of one process."""

    counts: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str) -> None:
        """Count one drop for ``reason``."""
        self.counts[reason] = self.counts.get(reason, 0) + 1

    @property
    def total(self) -> int:
        """All drops so far (what an agent reports in ``Telemetry.dropped``)."""
        return sum(self.counts.values())


class _RateLimitedLog:
    """One log line per reason per ``interval_s``, with the count suppressed in between."""

    def __init__(self, logger: logging.Logger, interval_s: float, clock: Callable[[], float]):
        self._logger = logger
        self._interval_s = interval_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def drop(self, reason: str, key: str, detail: str) -> None:
        now = self._clock()
        last = self._last.get(reason)
        if last is not None and now - last < self._interval_s:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return
        self._logger.warning(
            "dropped message reason=%s key=%s detail=%s suppressed=%d",
            reason,
            key,
            detail[:200],
            self._suppressed.get(reason, 0),
        )
        self._last[reason] = now
        self._suppressed[reason] = 0


def _member_types(expected: Any) -> tuple[type, ...]:
    members = get_args(expected) or (expected,)
    for t in members:
        if t not in MESSAGE_TYPES:
            raise TypeError(f"{t!r} is not a wire message; use one of {', '.join(m.__name__ for m in MESSAGE_TYPES)}")
    return tuple(members)


@dataclass(frozen=True)
class _Spec:
    floats: tuple[str, ...]
    arrays: tuple[str, ...]


def _spec(t: type) -> _Spec:
    fields = msgspec.structs.fields(t)
    return _Spec(
        floats=tuple(f.name for f in fields if f.type is float), arrays=tuple(f.name for f in fields if f.type is bytes)
    )


_SPECS = {t: _spec(t) for t in MESSAGE_TYPES}
_PER_NEIGHBOR_ARRAYS: dict[type[Message], tuple[str, ...]] = {
    RangeBearing: ("ranges", "bearings"),
    OperatorCommand: ("sigma_translation", "sigma_rotation", "sigma_scaling"),
    Telemetry: ("ranges", "bearings", "errors", "muhat"),
}
_PER_NEIGHBOR_LISTS: dict[type[Message], tuple[str, ...]] = {Telemetry: ("estimates", "tracked")}


class Decoder:
    """A validating decoder for one expected message type or a union of them.

    ``expected``: a message class (``VelocityCommand``) or a union (``ScanMessage``,
    ``Message``). ``fleet``: messages on another fleet's keys are dropped. ``robots``: if
    given, ``Truth`` arrays must cover exactly this many robots. ``beams``: if given, a
    ``Scan`` must have exactly this many ranges. ``stats`` may be shared between decoders;
    ``clock`` [s] only paces the drop log.
    """

    def __init__(
        self,
        expected: Any,
        fleet: str,
        *,
        max_bytes: int = MAX_PAYLOAD_BYTES,
        robots: int | None = None,
        beams: int | None = None,
        stats: DropStats | None = None,
        log_interval_s: float = LOG_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
    ):
        if max_bytes < 1:
            raise ValueError(f"max_bytes {max_bytes} must be >= 1")
        self.types = _member_types(expected)
        self.fleet = keys.check_fleet(fleet)
        self.max_bytes = int(max_bytes)
        self.robots = robots
        self.beams = beams
        self.stats = stats if stats is not None else DropStats()
        self.decoded = 0
        expected_type = self.types[0] if len(self.types) == 1 else Union[self.types]  # noqa: UP007
        self._decoder = msgspec.msgpack.Decoder(expected_type)
        self._log = _RateLimitedLog(logger or log, log_interval_s, clock)

    @property
    def dropped(self) -> int:
        """Messages dropped so far (all reasons, including other decoders sharing ``stats``)."""
        return self.stats.total

    def decode(self, key: str, payload: Any) -> Message | None:
        """The validated message, or None (counted and logged) if it must be dropped.

        ``payload``: ``bytes``-like, or anything with ``to_bytes()`` (a ``zenoh.ZBytes``).
        Never raises.
        """
        key = str(key)
        try:
            msg = self._decode(key, payload)
        except _Invalid as exc:
            self._drop(exc.reason, key, exc.detail)
            return None
        except Exception as exc:  # noqa: BLE001 - a process loop must never see a decode error
            self._drop("invalid", key, f"{type(exc).__name__}: {exc}")
            return None
        self.decoded += 1
        return msg

    def decode_sample(self, sample: Any) -> Message | None:
        """``decode(str(sample.key_expr), sample.payload)`` for a ``zenoh.Sample``; never raises."""
        try:
            key, payload = str(sample.key_expr), sample.payload
        except Exception as exc:  # noqa: BLE001
            self._drop("invalid", "?", f"{type(exc).__name__}: {exc}")
            return None
        return self.decode(key, payload)

    def _drop(self, reason: str, key: str, detail: str) -> None:
        self.stats.add(reason)
        self._log.drop(reason, key, detail)

    def _decode(self, key: str, payload: Any) -> Message:  # noqa: C901 - the decoder's checks in order, each its own drop reason
        if isinstance(payload, (bytes, bytearray, memoryview)):
            data = payload
        elif isinstance(payload, int) or not callable(getattr(payload, "to_bytes", None)):
            raise _Invalid("invalid", f"payload of type {type(payload).__name__} is not bytes")
        else:
            data = payload.to_bytes()
        if len(data) > self.max_bytes:
            raise _Invalid("oversize", f"{len(data)} bytes > limit {self.max_bytes}")
        try:
            fleet, kind, robot = keys.parse(key)
        except ValueError as exc:
            raise _Invalid("bad_key", str(exc)) from None
        if fleet != self.fleet:
            raise _Invalid("wrong_fleet", f"key fleet {fleet!r}, expected {self.fleet!r}")
        try:
            msg = self._decoder.decode(data)
        except msgspec.ValidationError as exc:
            raise _Invalid("schema", str(exc)) from None
        except msgspec.DecodeError as exc:
            raise _Invalid("undecodable", str(exc)) from None
        t = type(msg)
        if t not in KIND_TYPES[kind]:
            raise _Invalid("wrong_kind", f"{t.__name__} on a {kind} key")
        if robot is not None and msg.robot != robot:
            raise _Invalid("robot_mismatch", f"robot={msg.robot} on key for robot {robot}")
        if t is WorldMeta and msg.fleet != self.fleet:
            raise _Invalid("wrong_fleet", f"fleet={msg.fleet!r}, expected {self.fleet!r}")
        self._check_values(msg, t)
        return cast(Message, msg)  # msgspec decoded it against the Message union

    def _check_values(self, msg: Any, t: type[Message]) -> None:  # noqa: C901 - one check per field kind (finite, length, flags), each its own drop reason
        spec = _SPECS[t]
        for name in spec.floats:
            v = getattr(msg, name)
            if v - v != 0.0:  # inf - inf and nan - nan are nan: not finite
                raise _Invalid("non_finite", f"{name}={v}")
        counts: dict[str, int] = {}
        datas = []
        for name in spec.arrays:
            data = getattr(msg, name)
            if len(data) % F32.itemsize:
                raise _Invalid("bad_array", f"{name}: {len(data)} bytes is not a whole number of float32")
            counts[name] = len(data) // F32.itemsize
            datas.append(data)
        if datas:
            # one pass over every array: a float64 sum of float32 values cannot overflow, and is
            # finite exactly when every value is
            joined = datas[0] if len(datas) == 1 else b"".join(datas)
            if not math.isfinite(np.frombuffer(joined, dtype=F32).sum(dtype=np.float64)):
                bad = next(n for n, d in zip(spec.arrays, datas) if not np.isfinite(np.frombuffer(d, dtype=F32)).all())
                raise _Invalid("non_finite", f"{bad} has non-finite values")
        neighbors = getattr(msg, "neighbors", None)
        if neighbors is not None:
            if len(set(neighbors)) != len(neighbors) or any(n < 1 or n == msg.robot for n in neighbors):
                raise _Invalid("bad_neighbors", f"neighbors={neighbors} for robot {msg.robot}")
            for name in _PER_NEIGHBOR_ARRAYS.get(t, ()):
                if counts[name] != len(neighbors):
                    raise _Invalid("bad_array", f"{name}: {counts[name]} values for {len(neighbors)} neighbours")
            for name in _PER_NEIGHBOR_LISTS.get(t, ()):
                if len(getattr(msg, name)) != len(neighbors):
                    raise _Invalid(
                        "bad_array", f"{name}: {len(getattr(msg, name))} flags for {len(neighbors)} neighbours"
                    )
        if t is Scan and (counts["ranges"] == 0 or msg.angle_increment <= 0 or msg.sweep_period < 0):
            raise _Invalid(
                "bad_array",
                f"ranges: {counts['ranges']} beams, angle_increment={msg.angle_increment}, "
                f"sweep_period={msg.sweep_period}",
            )
        if t is Scan and self.beams is not None and counts["ranges"] != self.beams:
            raise _Invalid("bad_array", f"ranges: {counts['ranges']} beams, expected {self.beams}")
        if t is Truth:
            n = counts["headings"]
            if self.robots is not None and n != self.robots:
                raise _Invalid("bad_array", f"headings: {n} robots, expected {self.robots}")
            for name in ("positions", "velocities"):
                if counts[name] != 2 * n:
                    raise _Invalid("bad_array", f"{name}: {counts[name]} values for {n} robots (expected {2 * n})")


def decoder_for_kind(kind: str, fleet: str, **kwargs: Any) -> Decoder:
    """A :class:`Decoder` for the message types of one key kind (``"scan"``, ``"cmd"``, ...)."""
    if kind not in KIND_TYPES:
        raise ValueError(f"unknown key kind {kind!r}; kinds are {', '.join(KIND_TYPES)}")
    types = KIND_TYPES[kind]
    return Decoder(types[0] if len(types) == 1 else Union[types], fleet, **kwargs)  # noqa: UP007


def any_decoder(fleet: str, **kwargs: Any) -> Decoder:
    """A :class:`Decoder` for every message type (the recorder's); kinds are still checked."""
    return Decoder(Message, fleet, **kwargs)
