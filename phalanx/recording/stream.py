"""Reading a recording incrementally, from any log time on (what a replay needs).

:class:`RecordingStream` opens an MCAP file once; :meth:`RecordingStream.messages` yields
``(log_time_ns, message)`` of Phalanx's own channels in log-time order from a start time, through
the summary and chunk index (only the chunks reached are read and decompressed, each as
:func:`phalanx.recording.reader.chunk_records` bounds it, so a chunk over the size limit or one
that lies about its size is skipped and counted in :attr:`RecordingStream.skipped`). A file
without a usable index (a crashed recording) is read whole once with
:func:`phalanx.recording.read_messages` and served from memory. Foxglove channels, undecodable
messages and log times out of range are skipped.
"""

from __future__ import annotations

import heapq
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex, McapRecord, Message

from phalanx.errors import InputError
from phalanx.recording import codec
from phalanx.recording.segment_io import MAGIC, MAX_LOG_TIME_NS, BadChunk, chunk_limit, chunk_records, read_messages
from phalanx.wire import keys


def _phalanx_topic(topic: str) -> bool:
    try:
        keys.parse(topic)
        return True
    except ValueError:
        return False


class RecordingStream:
    """``start_ns``, ``end_ns`` [ns; log time] of the first and last message; ``indexed``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"recording {self.path} does not exist; check the path")
        self._file = open(self.path, "rb")
        if self._file.read(8) != MAGIC:
            self._file.close()
            raise InputError(f"{self.path} is not an MCAP file; give a recording written by phalanx")
        self._size = self._file.seek(0, 2)
        self._file.seek(0)
        self._reader = make_reader(self._file)
        self.skipped: Counter[str] = Counter()
        """Chunks and messages skipped, by reason."""
        try:
            summary = self._reader.get_summary()
        except Exception:  # noqa: BLE001 - a crashed recording has no usable summary
            summary = None
        stats = summary.statistics if summary is not None and summary.chunk_indexes else None
        self.indexed = stats is not None
        self._summary = summary
        self._all: list[tuple[int, object]] | None = None
        if stats is not None:
            self.start_ns = int(stats.message_start_time)
            self.end_ns = int(stats.message_end_time)
        else:
            self._all = [(m.log_time_ns, m.message) for m in read_messages(self.path).messages]
            if not self._all:
                self._file.close()
                raise InputError(f"{self.path} holds no Phalanx messages to replay")
            self.start_ns, self.end_ns = self._all[0][0], self._all[-1][0]

    def messages(self, start_ns: int = 0) -> Iterator[tuple[int, object]]:
        """Decoded messages with log time >= ``start_ns``, in log-time order."""
        summary = self._summary
        if self._all is not None or summary is None:
            yield from ((t, m) for t, m in self._all or [] if t >= start_ns)
            return
        for log_time, channel_id, message in self._indexed(summary.chunk_indexes, start_ns):
            channel = summary.channels.get(channel_id)
            if channel is None or channel.message_encoding != codec.MESSAGE_ENCODING:
                continue
            if not _phalanx_topic(channel.topic):
                continue
            schema = summary.schemas.get(channel.schema_id)
            cls = codec.type_for_schema(schema.name) if schema is not None else None
            if cls is None:
                continue
            try:
                yield log_time, codec.decode_json(message.data, cls)
            except Exception:  # noqa: BLE001 - a bad message is skipped, the replay goes on
                self.skipped["message that does not decode"] += 1
                continue

    def _indexed(self, chunk_indexes: list[ChunkIndex], start_ns: int) -> Iterator[tuple[int, int, Message]]:
        """``(log_time, channel id, message)`` from the chunks that reach ``start_ns``, merged
        in log-time order; a chunk is read only once every message before its start is out."""
        indexes = sorted(
            (c for c in chunk_indexes if c.message_end_time >= start_ns),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        heap: list[tuple[int, int, int, Message]] = []
        order = 0
        for index in indexes:
            while heap and heap[0][0] < index.message_start_time:
                t, _, cid, m = heapq.heappop(heap)
                yield t, cid, m
            for record in self._chunk(index):
                if isinstance(record, Message) and start_ns <= record.log_time <= MAX_LOG_TIME_NS:
                    heapq.heappush(heap, (record.log_time, order, record.channel_id, record))
                    order += 1
                elif isinstance(record, Message) and record.log_time > MAX_LOG_TIME_NS:
                    self.skipped["log time out of range"] += 1
        while heap:
            t, _, cid, m = heapq.heappop(heap)
            yield t, cid, m

    def _chunk(self, index: ChunkIndex) -> list[McapRecord]:
        """The records of the chunk ``index`` points at, or none (counted) if it is not a sound chunk."""
        f = self._file
        if not 0 <= index.chunk_start_offset < self._size - 9:
            self.skipped["chunk index pointing outside the file"] += 1
            return []
        f.seek(index.chunk_start_offset)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if opcode != Opcode.CHUNK or length > self._size - index.chunk_start_offset - 9:
            self.skipped["chunk index pointing at no chunk"] += 1
            return []
        try:
            chunk = Chunk.read(ReadDataStream(f))
            return chunk_records(chunk, chunk_limit(self._size), index.chunk_start_offset)
        except BadChunk as exc:
            self.skipped[exc.reason] += 1
        except Exception:  # noqa: BLE001 - the mcap package raises anything on a torn chunk
            self.skipped["chunk that does not read"] += 1
        return []

    def close(self) -> None:
        self._file.close()
