"""MCAP recordings (JSON messages with JSON Schema) and reading them back.

``McapRecorder(path, fleet)`` writes; ``read_recording(path) -> Recording`` reads (finished
files and files whose writer crashed alike). See :mod:`phalanx.recording.writer` and
:mod:`phalanx.recording.reader`.
"""

from phalanx.recording.reader import (
    CommandSeries,
    OperatorSeries,
    RecordedMessage,
    Recording,
    TelemetrySeries,
    TruthSeries,
    iter_messages,
    read_messages,
    read_recording,
)
from phalanx.recording.writer import McapRecorder

__all__ = [
    "CommandSeries",
    "McapRecorder",
    "OperatorSeries",
    "RecordedMessage",
    "Recording",
    "TelemetrySeries",
    "TruthSeries",
    "iter_messages",
    "read_messages",
    "read_recording",
]
