"""A recording's files read back, record by record: each segment's MCAP records streamed (a
crashed writer's torn tail skipped quietly), decoded into Phalanx messages (one that fails is
skipped and counted), and a run's segments (:mod:`phalanx.recording.segments`) read as one.

Hostile files: reading holds one chunk at a time, and a chunk is decompressed only if it
declares at most :func:`chunk_limit` bytes (:data:`MAX_CHUNK_BYTES`, and at most
:data:`MAX_CHUNK_RATIO` times the file's size), streamed, and never past what it declared. A
chunk over the limit, one whose data is not what it declares, or whose records are malformed,
is skipped; so is a message whose log time is beyond 2^63-1 ns or whose JSON does not decode
(too deep, not a message). Each skip is counted by reason in ``problems``."""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import lz4.frame
import zstandard
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from phalanx.errors import InputError, WireError
from phalanx.recording import codec
from phalanx.recording.segments import segments
from phalanx.wire import keys

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"

MAX_CHUNK_BYTES = 64 * 2**20
"""A chunk's decompressed size [bytes] the reader accepts at most; Phalanx's writers make
chunks of 1 MiB. Reading a recording holds one chunk and its decoded messages at a time."""

MAX_CHUNK_RATIO = 1000
"""A chunk may declare at most this many times the file's size, decompressed (a 136 KB file
cannot hold a 1.5 GiB chunk of anything Phalanx writes)."""

MAX_LOG_TIME_NS = 2**63 - 1
"""Log times beyond this [ns] (no int64 holds them) are out of range: such messages are skipped."""


def chunk_limit(file_size: int) -> int:
    """The largest decompressed chunk [bytes] the reader accepts in a file of ``file_size`` bytes."""
    return min(MAX_CHUNK_BYTES, MAX_CHUNK_RATIO * max(file_size, 1))


class BadChunk(ValueError):
    """A chunk the reader will not open: ``reason`` (a short, countable phrase) and ``detail``."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def chunk_records(chunk: Chunk, limit: int, offset: int) -> list[McapRecord]:
    """The records inside ``chunk`` (at byte ``offset`` of its file), decompressed only if it
    declares at most ``limit`` bytes and streamed no further; :class:`BadChunk` otherwise."""
    where = f"chunk at byte {offset} declares {chunk.uncompressed_size} bytes"
    if chunk.uncompressed_size > limit:
        raise BadChunk("chunk over the size limit", f"{where}, over the {limit} the reader accepts")
    try:
        data = _decompressed(chunk, chunk.uncompressed_size)
    except (ValueError, zstandard.ZstdError, RuntimeError) as exc:
        raise BadChunk("chunk that does not decompress", f"{where} ({type(exc).__name__}: {exc})") from None
    if len(data) != chunk.uncompressed_size:
        held = "more" if len(data) > chunk.uncompressed_size else str(len(data))
        raise BadChunk("chunk whose size lies", f"{where} and holds {held}")
    try:
        return breakup_chunk(dataclasses.replace(chunk, compression="", data=data))
    except Exception as exc:  # noqa: BLE001 - the mcap package raises anything on a malformed chunk
        raise BadChunk("chunk with malformed records", f"{where} ({type(exc).__name__})") from None


def _decompressed(chunk: Chunk, limit: int) -> bytes:
    """``chunk``'s data decompressed, streamed, reading at most ``limit`` + 1 bytes."""
    if chunk.compression == "":
        return bytes(chunk.data[: limit + 1])
    if chunk.compression == "zstd":
        out = bytearray()
        with zstandard.ZstdDecompressor().stream_reader(chunk.data) as r:
            while len(out) <= limit:
                piece = r.read(min(1 << 20, limit + 1 - len(out)))
                if not piece:
                    break
                out += piece
        return bytes(out)
    if chunk.compression == "lz4":
        return bytes(lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=limit + 1))
    raise ValueError(f"unknown compression {chunk.compression!r}")


class RecordedMessage(NamedTuple):
    """One decoded message: its topic (key expression), log time [ns] and the message."""

    topic: str
    log_time_ns: int
    message: object


@dataclass(frozen=True)
class RawRead:
    """Everything decoded from a file, in log-time order, plus how the read went."""

    messages: list[RecordedMessage]
    complete: bool
    truncated: bool
    problems: list[str]
    metadata: dict[str, dict[str, str]]


def decode_record(schema: Schema | None, channel: Channel, data: bytes) -> object:
    if channel.message_encoding != codec.MESSAGE_ENCODING:
        raise WireError(f"channel {channel.topic!r} has message encoding {channel.message_encoding!r}, not json")
    cls = codec.type_for_schema(schema.name) if schema is not None else None
    return codec.decode_json(data, cls)


class SegmentRecords:
    """One MCAP file's message records, streamed: iterate it for ``(schema, channel, record)``.

    Reads the records linearly from the start, one chunk in memory at a time (the ``mcap``
    package's indexed reader, in insert order, decodes every chunk before it yields the first
    message), stopping quietly at a damaged or truncated tail. After iterating, ``complete``
    (the file has a summary: its writer finished), ``truncated`` (bytes after the last complete
    record were skipped), ``metadata`` and ``problems`` tell how it went.
    """

    def __init__(self, path: Path):
        self.path = path
        self.complete = False
        self.truncated = False
        self.skipped_bytes = 0
        self.metadata: dict[str, dict[str, str]] = {}
        self.problems: list[str] = []
        self.skipped: Counter[str] = Counter()
        """Records skipped, by reason (``chunk over the size limit``, ``log time out of range``, ...)."""

    def _skip(self, reason: str, detail: str) -> None:
        self.skipped[reason] += 1
        if self.skipped[reason] <= 3:
            self.problems.append(f"{reason}: {detail}; skipped")
        elif self.skipped[reason] == 4:
            self.problems.append(f"{reason}: more of these skipped (counted at the end)")

    def _summarise_skips(self) -> None:
        for reason, n in sorted(self.skipped.items()):
            if n > 3:
                self.problems.append(f"{reason}: {n} in all skipped")

    def _chunk_records(self, chunk: Chunk, limit: int, offset: int) -> list[McapRecord]:
        """The records of ``chunk``, or none (counted as skipped) if it is not what it says."""
        try:
            return chunk_records(chunk, limit, offset)
        except BadChunk as exc:
            self._skip(exc.reason, exc.detail)
            return []

    def __iter__(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        with open(self.path, "rb") as f:
            if f.read(8) != MAGIC:
                raise InputError(f"{self.path} is not an MCAP file (bad magic); give a recording written by phalanx")
            self.complete = self._has_summary(f)
            f.seek(0)
            yield from self._linear(f)
            self._summarise_skips()

    @staticmethod
    def _has_summary(f: BinaryIO) -> bool:
        f.seek(-8, 2)
        if f.read(8) != MAGIC:
            return False
        f.seek(0)
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:  # noqa: BLE001 - no footer, or a summary a crash left half-written
            return False
        return summary is not None and bool(summary.chunk_indexes)

    def _linear(self, f: BinaryIO) -> Iterator[tuple[Schema | None, Channel, Message]]:  # noqa: C901 - one branch per MCAP record type while streaming, and the torn tail
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        size = f.seek(0, 2)
        f.seek(0)
        good_end = 0
        limit = chunk_limit(size)
        # a record longer than the file is a lie: the reader stops there instead of reading it
        records = StreamReader(f, skip_magic=False, emit_chunks=True, record_size_limit=size).records
        unknown = 0
        pending: list[McapRecord] = []
        while True:
            try:
                if pending:
                    record = pending.pop()
                else:
                    offset = good_end
                    record = next(records)
                    good_end = f.tell()
                    if isinstance(record, Chunk):
                        pending = self._chunk_records(record, limit, offset)[::-1]
                        continue
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - a crashed writer leaves a partial record: keep what came before
                if good_end < size:
                    self.truncated = True
                    self.skipped_bytes = size - good_end
                    self.problems.append(
                        f"skipped {size - good_end} bytes of a damaged or truncated record at the "
                        f"end ({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})"
                    )
                break
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is None:
                    unknown += 1
                    if unknown <= 5:
                        self.problems.append(f"message on unknown channel {record.channel_id} skipped")
                    continue
                if record.log_time > MAX_LOG_TIME_NS:
                    self._skip("log time out of range", f"{ch.topic} at {record.log_time} ns")
                    continue
                yield schemas.get(ch.schema_id), ch, record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)


class Decodes:
    """Decodes recorded messages; one that fails is skipped, counted, and the first
    :attr:`NOTED` of them are noted in ``problems`` (:meth:`summarise` adds the count)."""

    NOTED = 5

    def __init__(self, problems: list[str]):
        self.problems = problems
        self.bad = 0

    def __call__(self, schema: Schema | None, channel: Channel, record: Message) -> object | None:
        try:
            return decode_record(schema, channel, record.data)
        except WireError as exc:
            self.bad += 1
            if self.bad <= self.NOTED:
                self.problems.append(f"{channel.topic} at {record.log_time} ns: {exc}")
            return None

    def summarise(self) -> None:
        if self.bad > self.NOTED:
            self.problems.append(f"{self.bad} messages in all could not be decoded and were skipped")


def existing_segments(path: str | Path) -> list[Path]:
    p = Path(path)
    if not p.exists():
        raise InputError(f"recording {p} does not exist; check the path")
    return segments(p)


def skipped_topic(topic: str, include_scans: bool) -> bool:
    """A topic the reader leaves out: a Foxglove channel (no Phalanx key), or a scan if not wanted."""
    try:
        kind = keys.parse(topic)[1]
    except ValueError:
        return True  # phalanx.recording.foxglove's channels
    return kind == "scan" and not include_scans


def stream_messages(path: str | Path, include_scans: bool = True) -> Iterator[RecordedMessage]:
    """The decoded messages of a recording and its later segments, streamed in file order.

    File order is the order they were written: log-time order up to the small reorderings of
    receipt (the distributed recorder) or of a scan stamped at its sweep's end (the simulator).
    Memory stays bounded by one chunk whatever the file's size. Messages that fail to decode
    are skipped (see :func:`read_messages` for the list of problems).
    """
    for seg_path in existing_segments(path):
        for schema, channel, record in SegmentRecords(seg_path):
            if skipped_topic(channel.topic, include_scans):
                continue
            try:
                msg = decode_record(schema, channel, record.data)
            except WireError:
                continue
            yield RecordedMessage(channel.topic, int(record.log_time), msg)


def read_messages(path: str | Path, include_scans: bool = True) -> RawRead:
    """Decode every message of a recording (and its later segments), sorted by log time (stable).

    Loads everything: for big files use :func:`stream_messages` or :func:`read_recording`.
    Uses the summary and index when a file has them, and otherwise reads its data records
    linearly, tolerating a truncated tail. Messages that fail to decode are skipped and listed
    in ``problems``.
    """
    paths = existing_segments(path)
    problems: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    messages = []
    complete, truncated = True, False
    decode = Decodes(problems)
    for seg_path in paths:
        seg = SegmentRecords(seg_path)
        for schema, channel, record in seg:
            if skipped_topic(channel.topic, include_scans):
                continue
            msg = decode(schema, channel, record)
            if msg is not None:
                messages.append(RecordedMessage(channel.topic, int(record.log_time), msg))
        complete, truncated = complete and seg.complete, truncated or seg.truncated
        problems += segment_problems(seg, len(paths))
        for name, values in seg.metadata.items():
            metadata.setdefault(name, values)  # the first segment's wins
    decode.summarise()
    messages.sort(key=lambda m: m.log_time_ns)
    for line in problems:
        log.warning("%s: %s", path, line)
    return RawRead(messages=messages, complete=complete, truncated=truncated, problems=problems, metadata=metadata)


def segment_problems(seg: SegmentRecords, n_segments: int) -> list[str]:
    return [f"{seg.path.name}: {p}" if n_segments > 1 else p for p in seg.problems]


def iter_messages(path: str | Path, include_scans: bool = True) -> Iterator[RecordedMessage]:
    """The decoded messages of a recording in log-time order (see :func:`read_messages`; loads
    the whole file first: :func:`stream_messages` streams)."""
    yield from read_messages(path, include_scans=include_scans).messages
