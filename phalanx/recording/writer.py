"""Writing recordings: every message of a fleet into one MCAP file.

One channel per Zenoh key expression (the topic is the key, ``phalanx/paper/telemetry/3``),
message encoding ``json`` and one ``jsonschema`` schema per message type (see
:mod:`phalanx.recording.codec`). The file is chunked and a chunk is closed and written out at
least every ``flush_interval_s`` of wall time (or every ``flush_every`` messages), so a crash of
the recording process loses at most about that much; :func:`phalanx.recording.read_recording`
reads such a file without its summary. :meth:`McapRecorder.close` writes the summary and index.

``log_time_ns`` is the recording's time base: world time in the lock-step simulator, wall time
at receipt in the distributed recorder. The reader maps it onto the world clock via ``Truth``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from phalanx.errors import InputError, WireError
from phalanx.recording import codec
from phalanx.recording.foxglove import FoxgloveChannels
from phalanx.wire import keys
from phalanx.wire.messages import (
    KIND_TYPES,
    MESSAGE_TYPES,
    Message,
)

log = logging.getLogger(__name__)

PROFILE = ""
LIBRARY = "phalanx-recording"
FORMAT = "phalanx-recording/1"


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class McapRecorder:
    """Records messages of fleet ``fleet`` to ``path`` (a file path, or a binary stream it does not own).

    ``flush_interval_s`` [s; wall time, from ``wall_clock``] and ``flush_every`` [messages] bound
    how much a crash loses: the chunk in progress is written out when either is reached.
    ``chunk_size`` [bytes] caps a chunk (uncompressed). ``include_scans=False`` drops ``Scan`` and
    ``RangeBearing`` messages (the biggest). ``foxglove`` also writes Foxglove's channels
    (:mod:`phalanx.recording.foxglove`). ``compression`` is ``"zstd"``, ``"lz4"`` or ``"none"``.

    Use as a context manager, or call :meth:`close`::

        with McapRecorder("run.mcap", "paper") as rec:
            rec.write(keys.truth("paper"), truth_msg, log_time_ns)
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        fleet: str,
        *,
        flush_interval_s: float = 1.0,
        flush_every: int | None = None,
        chunk_size: int = 1024 * 1024,
        include_scans: bool = True,
        compression: str = "zstd",
        wall_clock: Callable[[], float] = time.monotonic,
        foxglove: bool = False,
    ):
        self.fleet = keys.check_fleet(fleet)
        if not flush_interval_s > 0:
            raise InputError(f"flush_interval_s={flush_interval_s!r} must be > 0 s of wall time; 1.0 is a good default")
        if flush_every is not None and flush_every < 1:
            raise InputError(f"flush_every={flush_every!r} must be at least 1 message, or None to flush on time only")
        if chunk_size < 1:
            raise InputError(f"chunk_size={chunk_size!r} must be a positive number of bytes")
        if compression not in _COMPRESSION:
            raise InputError(f"compression={compression!r} is unknown; use one of {', '.join(_COMPRESSION)}")
        if not hasattr(Writer, "flush"):
            raise InputError("the installed mcap package has no Writer.flush(); install mcap 1.6 or newer")
        self.flush_interval_s = float(flush_interval_s)
        self.flush_every = flush_every
        self.include_scans = include_scans
        self._clock = wall_clock
        if isinstance(path, (str, Path)):
            self.path: Path | None = Path(path)
            self._stream: IO[bytes] = open(self.path, "wb")
            self._owns_stream = True
        else:
            self.path = None
            self._stream = path
            self._owns_stream = False
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._writer.add_metadata("phalanx", {"format": FORMAT, "fleet": self.fleet})
        self._schemas: dict[type, int] = {}
        self._channels: dict[tuple[str, type], int] = {}
        self._foxglove = FoxgloveChannels(self._writer, self.fleet, include_scans) if foxglove else None
        self._pending = 0
        self._last_flush = self._clock()
        self.messages_written = 0
        self.messages_skipped = 0
        self.flushes = 0
        self.closed = False
        self._stream.flush()

    # ------------------------------------------------------------------ context manager

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writing

    def _check(self, key: str, msg: Message) -> str:
        cls = type(msg)
        if cls not in MESSAGE_TYPES:
            raise WireError(f"cannot record a {cls.__name__} on {key!r}; only phalanx.wire.messages types are recorded")
        try:
            fleet, kind, robot = keys.parse(key)
        except ValueError as exc:
            raise WireError(f"{exc}; record on keys built by phalanx.wire.keys") from None
        if fleet != self.fleet:
            raise WireError(f"key {key!r} belongs to fleet {fleet!r}, but this recorder records fleet {self.fleet!r}")
        if cls not in KIND_TYPES[kind]:
            allowed = " or ".join(t.__name__ for t in KIND_TYPES[kind])
            raise WireError(f"a {cls.__name__} on {key!r}: {kind} keys carry {allowed}")
        if robot is not None and getattr(msg, "robot", robot) != robot:
            raise WireError(
                f"{cls.__name__} of robot {getattr(msg, 'robot', robot)} on {key!r}: the id does not match the key"
            )
        return kind

    def _channel(self, key: str, cls: type) -> int:
        cid = self._channels.get((key, cls))
        if cid is None:
            sid = self._schemas.get(cls)
            if sid is None:
                sid = self._writer.register_schema(
                    name=codec.schema_name(cls), encoding=codec.SCHEMA_ENCODING, data=codec.json_schema_bytes(cls)
                )
                self._schemas[cls] = sid
            cid = self._writer.register_channel(topic=key, message_encoding=codec.MESSAGE_ENCODING, schema_id=sid)
            self._channels[(key, cls)] = cid
        return cid

    def write(self, key: str, msg: Message, log_time_ns: int) -> bool:
        """Record ``msg`` received on ``key`` at ``log_time_ns`` [ns; recording time base].

        Returns False if the message was skipped (a scan with ``include_scans=False``). Raises
        :class:`phalanx.errors.WireError` if the key is not this fleet's or does not fit the message.
        """
        if self.closed:
            raise WireError("this recording is closed; open a new McapRecorder")
        kind = self._check(key, msg)
        if kind == "scan" and not self.include_scans:
            self.messages_skipped += 1
            return False
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise WireError(f"log_time_ns={log_time_ns} is negative; MCAP times are unsigned nanoseconds")
        cid = self._channel(key, type(msg))
        seq = getattr(msg, "seq", 0)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_time_ns,
            publish_time=log_time_ns,  # the sender's own stamp stays in the message; one time base in the file
            sequence=seq if 0 <= seq < 2**32 else 0,
            data=codec.encode_json(msg),
        )
        if self._foxglove is not None:
            self._foxglove.write(key, msg, log_time_ns)
        self.messages_written += 1
        self._pending += 1
        if (self.flush_every is not None and self._pending >= self.flush_every) or (
            self._clock() - self._last_flush >= self.flush_interval_s
        ):
            self.flush()
        return True

    def flush(self) -> None:
        """Write out the chunk in progress and flush the file (a crash after this loses nothing before it)."""
        if self.closed:
            return
        self._writer.flush()
        self._pending = 0
        self._last_flush = self._clock()
        self.flushes += 1

    def close(self) -> None:
        """Finish the file (last chunk, summary, index, footer) and close it if this recorder opened it."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
            self._stream.flush()
        finally:
            if self._owns_stream:
                self._stream.close()
        log.info(
            "recording closed: %d messages, %d skipped%s",
            self.messages_written,
            self.messages_skipped,
            f", {self.path}" if self.path else "",
        )
