"""A recording's files read back, record by record: each segment's MCAP records streamed (a
crashed writer's torn tail skipped quietly), decoded into Phalanx messages (one that fails is
skipped and counted), and a run's segments (:mod:`phalanx.recording.segments`) read as one."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from phalanx.errors import InputError, WireError
from phalanx.recording import codec
from phalanx.recording.segments import segments
from phalanx.wire import keys

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"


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

    def __iter__(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        with open(self.path, "rb") as f:
            if f.read(8) != MAGIC:
                raise InputError(f"{self.path} is not an MCAP file (bad magic); give a recording written by phalanx")
            self.complete = self._has_summary(f)
            f.seek(0)
            yield from self._linear(f)

    @staticmethod
    def _has_summary(f) -> bool:
        f.seek(-8, 2)
        if f.read(8) != MAGIC:
            return False
        f.seek(0)
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:  # noqa: BLE001 - no footer, or a summary a crash left half-written
            return False
        return summary is not None and bool(summary.chunk_indexes)

    def _linear(self, f):
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        size = f.seek(0, 2)
        f.seek(0)
        good_end = 0
        records = StreamReader(f, skip_magic=False).records
        unknown = 0
        while True:
            try:
                record = next(records)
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
            good_end = f.tell()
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
