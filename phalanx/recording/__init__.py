"""MCAP recordings (JSON messages with JSON Schema) and reading them back.

``McapRecorder(path, fleet)`` writes; ``read_recording(path) -> Recording`` reads (finished
files and files whose writer crashed alike, a run's segments as one, streamed);
``stream_messages(path)`` streams decoded messages; :func:`phalanx.recording.recover.recover`
(``phalanx recover``) turns a crashed file into a finished one. See
:mod:`phalanx.recording.writer`, :mod:`phalanx.recording.reader` (which feeds
:mod:`phalanx.recording.segment_io`'s records to :mod:`phalanx.recording.builder`, making
:mod:`phalanx.recording.model`), :mod:`phalanx.recording.segments` and
:mod:`phalanx.recording.recover`.
"""

from phalanx.recording.builder import RecordingBuilder
from phalanx.recording.model import CommandSeries, OperatorSeries, Recording, TelemetrySeries, TruthSeries
from phalanx.recording.reader import read_recording
from phalanx.recording.segment_io import RecordedMessage, iter_messages, read_messages, stream_messages
from phalanx.recording.writer import McapRecorder

__all__ = [
    "CommandSeries",
    "McapRecorder",
    "OperatorSeries",
    "RecordedMessage",
    "Recording",
    "RecordingBuilder",
    "TelemetrySeries",
    "TruthSeries",
    "iter_messages",
    "read_messages",
    "read_recording",
    "stream_messages",
]
