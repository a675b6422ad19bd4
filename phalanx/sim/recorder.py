"""The simulator's recording: written in its own process, or inline.

Under ``phalanx up`` the recorder is a process of its own; ``phalanx sim`` can do the same, so
that on a machine with more than one core the fleet's loops and the recording (decoding,
JSON, the Foxglove channels, compression) run side by side. Either way the same
:class:`RecordWriter` decodes each sample as the recorder process does, writes it and keeps
it for the report (:class:`~phalanx.recording.RecordingBuilder`), so both give the same file
and the same :class:`~phalanx.recording.Recording`.

:class:`ProcessRecorder` sends the samples ``(key, payload, log_time_ns)`` in batches down a
pipe (its buffer widened, so the loops rarely wait for it) to ``python -c`` running
:func:`child_main`, and receives the :class:`~phalanx.recording.Recording` back when it finishes. The
child ignores SIGINT (Ctrl-C reaches the whole process group; the simulator decides) and
finishes the file when the pipe ends, also when the simulator dies: what reached it is kept,
in a finished, indexed file.
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import struct
import subprocess
import sys
from pathlib import Path
from typing import IO

import phalanx
from phalanx.errors import InputError
from phalanx.recording import McapRecorder, Recording, RecordingBuilder
from phalanx.wire.codec import any_decoder

log = logging.getLogger(__name__)

BATCH = 512
"""Samples sent to the recording process at once."""

PIPE_BYTES = 1 << 20
"""The pipe buffer asked for [bytes] (Linux allows up to /proc/sys/fs/pipe-max-size, 1 MiB by default)."""

FINISH_TIMEOUT_S = 120.0
"""How long the simulator waits for the recording process to finish its file at the end [s]."""

_FRAME = struct.Struct("<Q")
_Sample = tuple[str, bytes, int]


class RecordWriter:
    """Decodes samples as the recorder process does, records them to ``out`` with Foxglove's
    channels, and keeps them for the report."""

    def __init__(self, out: Path, fleet: str, include_scans: bool):
        self.out = Path(out)
        self.fleet = fleet
        self.writer = McapRecorder(self.out, fleet, include_scans=include_scans, foxglove=True)
        self.decoder = any_decoder(fleet)
        self.builder = RecordingBuilder(include_scans)

    def record(self, key: str, payload: bytes, log_time_ns: int) -> None:
        msg = self.decoder.decode(key, payload)
        if msg is not None and self.writer.write(key, msg, log_time_ns):
            self.builder.add(key, log_time_ns, msg)

    def close(self) -> None:
        """Finish the file (summary and index) with what was recorded so far."""
        self.writer.close()

    def finish(self) -> Recording:
        """Finish the file; the :class:`~phalanx.recording.Recording` of what was recorded."""
        self.close()
        return self.builder.build(self.out, self.fleet)


class InlineRecorder:
    """:class:`RecordWriter` in the simulator's own process."""

    def __init__(self, out: Path, fleet: str, include_scans: bool):
        self._writer = RecordWriter(out, fleet, include_scans)
        self.record = self._writer.record

    def finish(self) -> Recording:
        return self._writer.finish()

    def abort(self) -> None:
        self._writer.close()


class MemoryRecorder:
    """No file: decodes the samples as the recorder does and keeps them for the report only
    (a sweep's run that was not asked to keep its recording)."""

    def __init__(self, fleet: str, include_scans: bool = False):
        self.fleet = fleet
        self.decoder = any_decoder(fleet)
        self.builder = RecordingBuilder(include_scans)

    def record(self, key: str, payload: bytes, log_time_ns: int) -> None:
        msg = self.decoder.decode(key, payload)
        if msg is not None:
            self.builder.add(key, log_time_ns, msg)

    def finish(self) -> Recording:
        return self.builder.build(Path("(in memory)"), self.fleet)

    def abort(self) -> None:
        pass


def _widen(pipe: IO[bytes]) -> None:
    """Widen the pipe's buffer to :data:`PIPE_BYTES` where the system allows it (Linux)."""
    try:
        import fcntl  # POSIX only: where it is missing, the pipe keeps its default size

        fcntl.fcntl(pipe.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
    except (ImportError, OSError):
        pass


def _write_frame(stream: IO[bytes], obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_FRAME.pack(len(data)))
    stream.write(data)


def _read_frame(stream: IO[bytes]) -> object | None:
    """The next frame's object, or None at the end of the stream (also a torn last frame)."""
    head = stream.read(_FRAME.size)
    if len(head) < _FRAME.size:
        return None
    (size,) = _FRAME.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        return None
    return pickle.loads(data)


class ProcessRecorder:
    """:class:`RecordWriter` in a process of its own; ``record`` only batches the sample.

    A full batch is written down the pipe from the loops' own thread (no thread to hand the GIL
    to); the pipe's buffer is widened (:data:`PIPE_BYTES`) so the loops do not wait while the
    child starts. ``log_level`` and ``log_format`` set up the child's logging (same stderr).
    """

    def __init__(
        self,
        out: Path,
        fleet: str,
        include_scans: bool,
        log_level: int | None = None,
        log_format: str = phalanx.LOG_FORMAT,
    ):
        level = logging.getLogger().getEffectiveLevel() if log_level is None else log_level
        env = dict(os.environ)
        root = str(Path(phalanx.__file__).resolve().parents[1])  # the same phalanx as this process
        env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        argv = [sys.executable, "-c", "from phalanx.sim.recorder import child_main; child_main()"]
        self._proc = subprocess.Popen(
            [*argv, str(out), fleet, "1" if include_scans else "0", str(level), log_format],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )
        assert self._proc.stdin is not None
        self._pipe: IO[bytes] = self._proc.stdin
        _widen(self._pipe)
        self._batch: list[_Sample] = []
        self._send_error: OSError | None = None

    def record(self, key: str, payload: bytes, log_time_ns: int) -> None:
        self._batch.append((key, payload, log_time_ns))
        if len(self._batch) >= BATCH:
            self._flush()

    def _flush(self) -> None:
        if self._send_error is not None:
            raise InputError(f"the recording process stopped taking samples ({self._send_error}); see its log above")
        batch, self._batch = self._batch, []
        try:
            _write_frame(self._pipe, batch)
        except OSError as exc:  # BrokenPipeError: the child is gone
            self._send_error = exc

    def _end_input(self) -> None:
        try:
            self._pipe.close()
        except OSError:
            pass
        self._proc.stdin = None  # closed here: communicate() must not flush it again

    def finish(self) -> Recording:
        """Send what is left, let the child finish the file, and return its :class:`Recording`."""
        if self._batch:
            self._flush()
        self._end_input()
        try:
            out, _ = self._proc.communicate(timeout=FINISH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            raise InputError(
                f"the recording process did not finish its file within {FINISH_TIMEOUT_S:g} s; it was killed"
            ) from None
        result = pickle.loads(out) if self._proc.returncode == 0 and out else None
        if not isinstance(result, Recording):
            raise InputError(f"the recording process failed (exit status {self._proc.returncode}); see its log above")
        return result

    def abort(self) -> None:
        """End the child after an error: it finishes the file with what it has."""
        self._end_input()
        try:
            self._proc.communicate(timeout=FINISH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()


def child_main() -> None:
    """The recording process: ``out fleet include_scans log_level log_format`` on the command line,
    framed batches of samples on stdin until it ends, the pickled Recording on stdout at the end."""
    out, fleet, scans, level, fmt = sys.argv[1:6]
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=int(level), format=fmt, stream=sys.stderr)
    writer = RecordWriter(Path(out), fleet, scans == "1")
    stdin = sys.stdin.buffer
    try:
        while (batch := _read_frame(stdin)) is not None:
            for key, payload, t_ns in batch:  # type: ignore[attr-defined]
                writer.record(key, payload, t_ns)
    finally:
        recording = writer.finish()
    sys.stdout.buffer.write(pickle.dumps(recording, protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()
