"""Recovering a recording whose writer crashed: copy what is readable into a finished file.

A recorder or simulator killed mid-run leaves an MCAP file with chunks but no summary, no
index and no footer, maybe with a torn last record. Phalanx's own reader reads such a file
linearly, but the official ``mcap`` reader's ``make_reader(f)`` (a seeking reader on a file)
looks for the footer first and fails at once. :func:`recover` copies every complete record
(schemas, channels, messages byte for byte, metadata) into a new, chunked, indexed file that any
MCAP reader opens, and says what it skipped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from phalanx.errors import InputError
from phalanx.recording.segment_io import SegmentRecords

LIBRARY = "phalanx-recover"
RECOVERED = "phalanx.recovered"
"""The metadata record a recovered file carries: the file it came from (``from``), whether that
file's writer had finished (``writer_finished``), the bytes of a torn last record that were lost
(``torn_tail_bytes``) and the messages copied (``messages``). ``phalanx info`` shows it."""


@dataclass(frozen=True)
class Recovered:
    """What :func:`recover` copied: messages, channels, schemas; whether the input was already
    finished (``complete``) or had a torn tail (``truncated``); and the reader's ``problems``."""

    source: Path
    out: Path
    messages: int
    channels: int
    schemas: int
    complete: bool
    truncated: bool
    problems: list[str] = field(default_factory=list)

    def line(self) -> str:
        """One line for the command line."""
        state = "finished file" if self.complete else ("crashed, torn tail skipped" if self.truncated else "crashed")
        return (
            f"recovered {self.out} from {self.source} ({state}): {self.messages} messages on {self.channels} channels"
        )


def recover(source: str | Path, out: str | Path, *, force: bool = False) -> Recovered:
    """Copy the readable part of MCAP file ``source`` into a finished MCAP file ``out``.

    Messages keep their channel, log time, publish time, sequence and bytes. ``out`` must not
    exist unless ``force``; it is never ``source`` itself. Raises
    :class:`phalanx.errors.InputError` naming the problem if ``source`` is missing or not MCAP.
    """
    src, dst = Path(source), Path(out)
    if not src.exists():
        raise InputError(f"recording {src} does not exist; check the path")
    if dst.exists() and dst.resolve() == src.resolve():
        raise InputError(f"recover {src} into a new file, not over itself: give another OUT path")
    if dst.exists() and not force:
        raise InputError(f"{dst} already exists; give a new OUT path, or --force to replace it")
    segment = SegmentRecords(src)
    tmp = dst.with_name(dst.name + ".part")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages = 0
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile="", library=LIBRARY)
            for schema, channel, record in segment:
                cid = channel_ids.get(channel.id)
                if cid is None:
                    sid = 0
                    if schema is not None:
                        sid = schema_ids.get(schema.id)  # type: ignore[assignment]  # None is replaced below
                        if sid is None:
                            sid = schema_ids[schema.id] = writer.register_schema(
                                name=schema.name, encoding=schema.encoding, data=schema.data
                            )
                    cid = channel_ids[channel.id] = writer.register_channel(
                        topic=channel.topic,
                        message_encoding=channel.message_encoding,
                        schema_id=sid,
                        metadata=dict(channel.metadata),
                    )
                writer.add_message(
                    channel_id=cid,
                    log_time=record.log_time,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                    data=record.data,
                )
                messages += 1
            for name, values in segment.metadata.items():
                if name != RECOVERED:
                    writer.add_metadata(name, values)
            writer.add_metadata(
                RECOVERED,
                {
                    "from": src.name,
                    "writer_finished": "true" if segment.complete else "false",
                    "torn_tail_bytes": str(segment.skipped_bytes),
                    "messages": str(messages),
                },
            )
            writer.finish()
        tmp.replace(dst)
    finally:
        tmp.unlink(missing_ok=True)
    return Recovered(
        source=src,
        out=dst,
        messages=messages,
        channels=len(channel_ids),
        schemas=len(schema_ids),
        complete=segment.complete,
        truncated=segment.truncated,
        problems=list(segment.problems),
    )
