"""Reading recordings back as numpy arrays for analysis: the segments' records
(:mod:`phalanx.recording.segment_io`) fed to the builder (:mod:`phalanx.recording.builder`),
which makes the model (:mod:`phalanx.recording.model`).

:func:`read_recording` returns a :class:`Recording`: the resolved scenario (from the latest
``WorldMeta``), ground truth, and per-robot telemetry, velocity commands and operator commands.

Time: every series carries ``log_time_ns`` [ns; the recording's time base: world time in the
lock-step simulator, wall time at receipt in the distributed recorder] and ``t`` [s], the log
time mapped onto the world clock: ``t = (log_time_ns - time_origin_ns) / 1e9`` where
``time_origin_ns`` is the (lower) median of ``log_time_ns - stamp`` over the truth samples (0 in the
lock-step simulator). So telemetry, commands and truth share one axis and are aligned by log
time, never by the senders' own stamps (each agent stamps with its own offset, skewed clock).

A file whose writer crashed (no summary, maybe a truncated last chunk) is read linearly up to
the last complete record; :attr:`Recording.complete` and :attr:`Recording.truncated` say so. A
file that ``phalanx recover`` wrote is complete, and :attr:`Recording.recovered` says where it
came from and what was lost.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

from phalanx.recording.builder import MAX_PER_KEY, RecordingBuilder
from phalanx.recording.model import Recording
from phalanx.recording.recover import RECOVERED
from phalanx.recording.segment_io import Decodes, SegmentRecords, existing_segments, segment_problems

log = logging.getLogger(__name__)


def read_recording(path: str | Path, include_scans: bool = False, max_per_key: int = MAX_PER_KEY) -> Recording:
    """Read a Phalanx MCAP recording (finished or not, with its later segments) into a :class:`Recording`.

    ``path`` is the first segment (``run.mcap``): ``run.001.mcap``, ``run.002.mcap``, ... next to
    it are read after it as one recording (a path naming a later segment reads that file only).
    The files are streamed: the arrays are built while reading, one chunk in memory at a time,
    and each key keeps at most ``max_per_key`` messages: a key with more (a long run, or a flood
    on that key) is decimated uniformly, every 2nd, 4th, ... message kept, listed in
    :attr:`Recording.decimated`. ``message_counts`` counts every message read, kept or not
    (scans only with ``include_scans``). ``include_scans`` also decodes the (big) ``Scan`` / ``RangeBearing``
    messages into ``Recording.scans``. Raises :class:`phalanx.errors.InputError` if the file is
    missing or not an MCAP file.
    """
    builder = RecordingBuilder(include_scans, max_per_key)
    paths = existing_segments(path)
    problems: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    complete, truncated = True, False
    decode = Decodes(problems)
    for seg_path in paths:
        seg = SegmentRecords(seg_path)
        for schema, channel, record in seg:
            topic = channel.topic
            t_ns = int(record.log_time)
            if not builder.wants(topic, t_ns):
                continue
            msg = decode(schema, channel, record)
            if msg is not None:
                builder.keep(topic, t_ns, msg)
        complete, truncated = complete and seg.complete, truncated or seg.truncated
        problems += segment_problems(seg, len(paths))
        for name, values in seg.metadata.items():
            metadata.setdefault(name, values)
    decode.summarise()
    rec = builder.build(
        path,
        metadata.get("phalanx", {}).get("fleet", ""),
        complete,
        truncated,
        problems,
        paths,
    )
    for line in rec.problems:
        log.warning("%s: %s", path, line)
    if RECOVERED in metadata:
        rec = dataclasses.replace(rec, recovered=dict(metadata[RECOVERED]))
    return rec
