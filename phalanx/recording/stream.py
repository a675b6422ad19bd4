"""Reading a recording incrementally, from any log time on (what a replay needs).

:class:`RecordingStream` opens an MCAP file once; :meth:`RecordingStream.messages` yields
``(log_time_ns, message)`` of Phalanx's own channels in log-time order from a start time, through
the summary and chunk index (only the chunks reached are read and decompressed). A file without
a usable index (a crashed recording) is read whole once with :func:`phalanx.recording.read_messages`
and served from memory. Foxglove channels and undecodable messages are skipped.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from mcap.reader import make_reader

from phalanx.errors import InputError
from phalanx.recording import codec
from phalanx.recording.segment_io import MAGIC, read_messages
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
        self._file.seek(0)
        self._reader = make_reader(self._file)
        try:
            summary = self._reader.get_summary()
        except Exception:  # noqa: BLE001 - a crashed recording has no usable summary
            summary = None
        stats = summary.statistics if summary is not None and summary.chunk_indexes else None
        self.indexed = stats is not None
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
        if self._all is not None:
            yield from ((t, m) for t, m in self._all if t >= start_ns)
            return
        for schema, channel, message in self._reader.iter_messages(starting_at=start_ns, log_time_order=True):
            if channel.message_encoding != codec.MESSAGE_ENCODING or not _phalanx_topic(channel.topic):
                continue
            cls = codec.type_for_schema(schema.name) if schema is not None else None
            if cls is None:
                continue
            try:
                yield message.log_time, codec.decode_json(message.data, cls)
            except Exception:  # noqa: BLE001 - a bad message is skipped, the replay goes on
                continue

    def close(self) -> None:
        self._file.close()
