"""What a recording holds, without decoding it (``phalanx info``, like ``ros2 bag info``): its
segments, every channel with its schema, message count, first and last log time and rate, the
time span, and whether the file was recovered from a crashed writer and what was lost.

Records are streamed one chunk at a time (:class:`~phalanx.recording.segment_io.SegmentRecords`),
so memory does not grow with the file; messages are counted, never decoded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from phalanx.recording.recover import RECOVERED
from phalanx.recording.segment_io import SegmentRecords, existing_segments


@dataclass
class ChannelInfo:
    """One channel (topic) over all segments: its schema and encoding, how many messages, when."""

    topic: str
    schema: str
    encoding: str
    messages: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float | None:
        """Messages per second between the first and the last (None for fewer than two)."""
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.messages - 1) / span if self.messages > 1 and span > 0 else None


@dataclass
class SegmentInfo:
    """One file of the recording: its size, whether its writer finished, a torn tail skipped."""

    path: Path
    bytes: int
    complete: bool
    truncated: bool
    skipped_bytes: int
    problems: list[str] = field(default_factory=list)


@dataclass
class RecordingInfo:
    """Everything ``phalanx info`` prints. ``recovered`` is the ``phalanx.recovered`` metadata of a
    file ``phalanx recover`` wrote (None otherwise)."""

    path: Path
    segments: list[SegmentInfo]
    channels: list[ChannelInfo]
    metadata: dict[str, dict[str, str]]
    recovered: dict[str, str] | None

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels)

    @property
    def start_ns(self) -> int | None:
        return min((c.first_ns for c in self.channels if c.messages), default=None)

    @property
    def end_ns(self) -> int | None:
        return max((c.last_ns for c in self.channels if c.messages), default=None)

    @property
    def duration_s(self) -> float:
        start, end = self.start_ns, self.end_ns
        return 0.0 if start is None or end is None else (end - start) / 1e9

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "messages": self.messages,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "complete": all(s.complete for s in self.segments),
            "truncated": any(s.truncated for s in self.segments),
            "recovered": self.recovered,
            "segments": [{**asdict(s), "path": str(s.path)} for s in self.segments],
            "channels": [{**asdict(c), "rate_hz": c.rate_hz} for c in self.channels],
            "metadata": self.metadata,
        }

    def lines(self) -> list[str]:
        finished = all(s.complete for s in self.segments)
        state = "complete" if finished else "NOT finished (its writer crashed; phalanx recover finishes it)"
        out = [
            f"file:       {self.path}",
            f"segments:   {len(self.segments)} ({', '.join(s.path.name for s in self.segments)}), "
            f"{sum(s.bytes for s in self.segments)} bytes",
            f"state:      {state}",
        ]
        torn = sum(s.skipped_bytes for s in self.segments)
        if torn:
            out.append(f"torn tail:  {torn} bytes skipped")
        if self.recovered is not None:
            r = self.recovered
            lost = r.get("torn_tail_bytes", "0")
            was = "finished" if r.get("writer_finished") == "true" else "crashed"
            out.append(f"recovered:  from {r.get('from', '?')} (its writer {was}; {lost} bytes of a torn tail lost)")
        start, end = self.start_ns, self.end_ns
        if start is not None and end is not None:
            out.append(f"duration:   {self.duration_s:.3f} s (log time {start} .. {end} ns)")
        out.append(f"messages:   {self.messages}")
        width = max((len(c.topic) for c in self.channels), default=5)
        out.append(f"channels:   {len(self.channels)}")
        out.append(f"  {'topic':<{width}}  {'messages':>9}  {'rate [Hz]':>9}  schema")
        for c in self.channels:
            rate = f"{c.rate_hz:9.2f}" if c.rate_hz is not None else f"{'-':>9}"
            out.append(f"  {c.topic:<{width}}  {c.messages:>9}  {rate}  {c.schema or '(none)'} ({c.encoding})")
        return out


def recording_info(path: str | Path) -> RecordingInfo:
    """Count what ``path`` (the first segment; later segments beside it are read too) holds."""
    channels: dict[str, ChannelInfo] = {}
    segments: list[SegmentInfo] = []
    metadata: dict[str, dict[str, str]] = {}
    paths = existing_segments(path)
    for seg_path in paths:
        seg = SegmentRecords(seg_path)
        for schema, channel, record in seg:
            c = channels.get(channel.topic)
            if c is None:
                name = schema.name if schema is not None else ""
                c = channels[channel.topic] = ChannelInfo(channel.topic, name, channel.message_encoding)
            t = int(record.log_time)
            c.first_ns = t if c.messages == 0 else min(c.first_ns, t)
            c.last_ns = t if c.messages == 0 else max(c.last_ns, t)
            c.messages += 1
        segments.append(
            SegmentInfo(seg_path, seg_path.stat().st_size, seg.complete, seg.truncated, seg.skipped_bytes, seg.problems)
        )
        for name, values in seg.metadata.items():
            metadata.setdefault(name, values)
    return RecordingInfo(
        Path(path), segments, sorted(channels.values(), key=lambda c: c.topic), metadata, metadata.get(RECOVERED)
    )
