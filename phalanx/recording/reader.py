"""Reading recordings back as numpy arrays for analysis.

:func:`read_recording` returns a :class:`Recording`: the resolved scenario (from the latest
``WorldMeta``), ground truth, and per-robot telemetry, velocity commands and operator commands.

Time: every series carries ``log_time_ns`` [ns; the recording's time base: world time in the
lock-step simulator, wall time at receipt in the distributed recorder] and ``t`` [s], the log
time mapped onto the world clock: ``t = (log_time_ns - time_origin_ns) / 1e9`` where
``time_origin_ns`` is the (lower) median of ``log_time_ns - stamp`` over the truth samples (0 in the
lock-step simulator). So telemetry, commands and truth share one axis and are aligned by log
time, never by the senders' own stamps (each agent stamps with its own offset, skewed clock).

A file whose writer crashed (no summary, maybe a truncated last chunk) is read linearly up to
the last complete record; :attr:`Recording.complete` and :attr:`Recording.truncated` say so.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from phalanx.errors import InputError, WireError
from phalanx.recording import codec
from phalanx.recording.segments import segments
from phalanx.scenario.schema import Scenario, scenario_from_json
from phalanx.wire import keys
from phalanx.wire.messages import (
    OperatorCommand,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    WorldMeta,
    unpack_f32,
)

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


def _decode(schema: Schema | None, channel: Channel, data: bytes) -> object:
    if channel.message_encoding != codec.MESSAGE_ENCODING:
        raise WireError(f"channel {channel.topic!r} has message encoding {channel.message_encoding!r}, not json")
    cls = codec.type_for_schema(schema.name) if schema is not None else None
    return codec.decode_json(data, cls)


class _Segment:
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


class _Decodes:
    """Decodes recorded messages; one that fails is skipped, counted, and the first
    :attr:`NOTED` of them are noted in ``problems`` (:meth:`summarise` adds the count)."""

    NOTED = 5

    def __init__(self, problems: list[str]):
        self.problems = problems
        self.bad = 0

    def __call__(self, schema: Schema | None, channel: Channel, record: Message) -> object | None:
        try:
            return _decode(schema, channel, record.data)
        except WireError as exc:
            self.bad += 1
            if self.bad <= self.NOTED:
                self.problems.append(f"{channel.topic} at {record.log_time} ns: {exc}")
            return None

    def summarise(self) -> None:
        if self.bad > self.NOTED:
            self.problems.append(f"{self.bad} messages in all could not be decoded and were skipped")


def _existing(path: str | Path) -> list[Path]:
    p = Path(path)
    if not p.exists():
        raise InputError(f"recording {p} does not exist; check the path")
    return segments(p)


def _skipped(topic: str, include_scans: bool) -> bool:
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
    for seg_path in _existing(path):
        for schema, channel, record in _Segment(seg_path):
            if _skipped(channel.topic, include_scans):
                continue
            try:
                msg = _decode(schema, channel, record.data)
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
    paths = _existing(path)
    problems: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    messages = []
    complete, truncated = True, False
    decode = _Decodes(problems)
    for seg_path in paths:
        seg = _Segment(seg_path)
        for schema, channel, record in seg:
            if _skipped(channel.topic, include_scans):
                continue
            msg = decode(schema, channel, record)
            if msg is not None:
                messages.append(RecordedMessage(channel.topic, int(record.log_time), msg))
        complete, truncated = complete and seg.complete, truncated or seg.truncated
        problems += _prefixed(seg, len(paths))
        for name, values in seg.metadata.items():
            metadata.setdefault(name, values)  # the first segment's wins
    decode.summarise()
    messages.sort(key=lambda m: m.log_time_ns)
    for line in problems:
        log.warning("%s: %s", path, line)
    return RawRead(messages=messages, complete=complete, truncated=truncated, problems=problems, metadata=metadata)


def _prefixed(seg: _Segment, n_segments: int) -> list[str]:
    return [f"{seg.path.name}: {p}" if n_segments > 1 else p for p in seg.problems]


def iter_messages(path: str | Path, include_scans: bool = True) -> Iterator[RecordedMessage]:
    """The decoded messages of a recording in log-time order (see :func:`read_messages`; loads
    the whole file first: :func:`stream_messages` streams)."""
    yield from read_messages(path, include_scans=include_scans).messages


# ---------------------------------------------------------------------- series


@dataclass(frozen=True, eq=False)
class TruthSeries:
    """Ground truth samples.

    ``t`` (T,) [s; world clock] (the ``Truth`` stamps), ``log_time_ns`` (T,) [ns],
    ``positions`` (T, n, 2) [m; world frame], ``headings`` (T, n) [rad; world frame],
    ``velocities`` (T, n, 2) [m/s; world frame], ``dropped`` (T,) the world's dropped-message count.
    """

    t: np.ndarray
    log_time_ns: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    velocities: np.ndarray
    dropped: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @property
    def speeds(self) -> np.ndarray:
        """Speed of each robot (T, n) [m/s]."""
        return np.linalg.norm(self.velocities, axis=2)

    @property
    def centroids(self) -> np.ndarray:
        """Centroid of the fleet (T, 2) [m; world frame]."""
        return self.positions.mean(axis=1)


@dataclass(frozen=True, eq=False)
class TelemetrySeries:
    """Robot ``robot``'s telemetry, one row per tick, in log-time order.

    Per-neighbour arrays are (K, len(neighbors)), columns in ``neighbors`` order (robot ids):
    ``ranges`` measured rho [m], ``bearings`` [rad; body frame], ``errors`` e_k as this robot sees
    them [m], ``muhat`` [m]; NaN where a tick did not report that neighbour. ``estimates`` and
    ``tracked`` are booleans (False where not reported). Per-tick arrays (K,): ``t`` [s; world
    clock via log time], ``log_time_ns`` [ns], ``stamp`` [s; the robot's own clock], ``seq``,
    ``tick_period`` [s; own clock], ``compute_time`` [s], ``scan_seq``, ``scan_age`` [s],
    ``scale``, ``vx``, ``vy`` [m/s; body frame], ``operator_seq``, ``dropped``; ``received`` maps a
    key suffix (``scan/3``) to its running count (K,) (0 before it first appears).
    """

    robot: int
    neighbors: list[int]
    t: np.ndarray
    log_time_ns: np.ndarray
    stamp: np.ndarray
    seq: np.ndarray
    tick_period: np.ndarray
    compute_time: np.ndarray
    scan_seq: np.ndarray
    scan_age: np.ndarray
    ranges: np.ndarray
    bearings: np.ndarray
    errors: np.ndarray
    muhat: np.ndarray
    estimates: np.ndarray
    tracked: np.ndarray
    scale: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    operator_seq: np.ndarray
    dropped: np.ndarray
    received: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.t)

    def column(self, neighbor: int) -> int:
        """Column of neighbour ``neighbor`` (robot id) in the per-neighbour arrays."""
        try:
            return self.neighbors.index(neighbor)
        except ValueError:
            raise InputError(
                f"robot {self.robot} never reported neighbour {neighbor}; its neighbours are {self.neighbors}"
            ) from None


@dataclass(frozen=True, eq=False)
class CommandSeries:
    """Robot ``robot``'s velocity commands: ``t`` [s; world clock via log time], ``log_time_ns``,
    ``stamp`` [s; its own clock], ``seq``, ``vx``, ``vy`` [m/s; body frame], all (K,)."""

    robot: int
    t: np.ndarray
    log_time_ns: np.ndarray
    stamp: np.ndarray
    seq: np.ndarray
    vx: np.ndarray
    vy: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class OperatorSeries:
    """Operator commands sent to robot ``robot`` (republished ones included), in log-time order.

    ``t`` [s; world clock via log time], ``log_time_ns``, ``seq``, ``scale``, ``scale_target``,
    ``scale_rate`` [1/s] (K,), ``labels`` and ``messages`` (the :class:`OperatorCommand` s).
    """

    robot: int
    t: np.ndarray
    log_time_ns: np.ndarray
    seq: np.ndarray
    scale: np.ndarray
    scale_target: np.ndarray
    scale_rate: np.ndarray
    labels: list[str]
    messages: list[OperatorCommand]

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording as arrays. See the module docstring for the time axis.

    ``scenario`` is the resolved scenario of the latest ``WorldMeta`` (None if the file has
    none); ``truth`` ground truth; ``telemetry``, ``commands``, ``operator`` per robot id;
    ``scans`` per robot id as ``(t, message)`` pairs when read with ``include_scans=True``.
    ``complete`` is False if a file has no summary (its writer did not finish), ``truncated``
    True if a damaged tail was skipped; ``problems`` lists what the reader skipped.
    ``segments`` are the files read (``run.mcap``, ``run.001.mcap``, ...); ``decimated`` maps a
    key that had more than ``max_per_key`` messages to the stride kept (every k-th message);
    ``message_counts`` counts the messages read per key, kept or not.
    """

    path: Path
    fleet: str
    scenario: Scenario | None
    time_origin_ns: int
    truth: TruthSeries
    telemetry: dict[int, TelemetrySeries]
    commands: dict[int, CommandSeries]
    operator: dict[int, OperatorSeries]
    scans: dict[int, list[tuple[float, Scan | RangeBearing]]]
    metas: list[WorldMeta]
    message_counts: dict[str, int]
    start_ns: int
    end_ns: int
    complete: bool
    truncated: bool
    problems: list[str] = field(default_factory=list)
    decimated: dict[str, int] = field(default_factory=dict)
    segments: list[Path] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Span of the log times of all messages [s]."""
        return max(0.0, (self.end_ns - self.start_ns) / 1e9)

    @property
    def robots(self) -> list[int]:
        """Robot ids (1..n), from the scenario, else from the truth arrays and the per-robot keys."""
        if self.scenario is not None:
            return [r.id for r in self.scenario.robots]
        ids = set(self.telemetry) | set(self.commands) | set(self.operator)
        if len(self.truth):
            ids |= set(range(1, self.truth.positions.shape[1] + 1))
        return sorted(ids)

    @property
    def n(self) -> int:
        return len(self.robots)

    def to_t(self, log_time_ns) -> np.ndarray:
        """Log times [ns] as times on the recording's axis [s; world clock]."""
        return (np.asarray(log_time_ns, dtype=np.int64) - self.time_origin_ns) / 1e9


def _f(values) -> np.ndarray:
    return np.asarray(values, dtype=float)


def _truth_series(items: list[tuple[int, Truth]], n_hint: int | None, problems: list[str]) -> TruthSeries:
    rows = []
    n = n_hint
    for log_ns, msg in items:
        if n is None:
            n = len(msg.positions) // 8
        if len(msg.positions) != 8 * n or len(msg.velocities) != 8 * n or len(msg.headings) != 4 * n:
            problems.append(f"truth at {log_ns} ns has arrays for a different fleet size; skipped")
            continue
        rows.append((log_ns, msg))
    n = n or 0
    if not rows:
        empty = np.zeros((0,))
        return TruthSeries(
            empty,
            np.zeros((0,), np.int64),
            np.zeros((0, n, 2)),
            np.zeros((0, n)),
            np.zeros((0, n, 2)),
            np.zeros((0,), np.int64),
        )

    def stacked(field: str, shape: tuple[int, ...]) -> np.ndarray:
        return unpack_f32(b"".join(getattr(m, field) for _, m in rows)).reshape(len(rows), *shape)

    return TruthSeries(
        t=_f([m.stamp for _, m in rows]),
        log_time_ns=np.array([ns for ns, _ in rows], dtype=np.int64),
        positions=stacked("positions", (n, 2)),
        headings=stacked("headings", (n,)),
        velocities=stacked("velocities", (n, 2)),
        dropped=np.array([m.dropped for _, m in rows], dtype=np.int64),
    )


def _fill_columns(arr: np.ndarray, rows: list[int], cols: list[int], values: list, f32: bool) -> None:
    """``arr[row, cols] = value`` for each row and its value (float32 bytes if ``f32``, else a
    sequence); a value whose length does not fit ``cols`` leaves its row as it was."""
    if not cols:
        return
    width = 4 * len(cols) if f32 else len(cols)
    if all(len(v) == width for v in values):  # every row fits: one array for the group
        block = unpack_f32(b"".join(values)).reshape(len(rows), len(cols)) if f32 else values
        arr[np.ix_(rows, cols)] = block
        return
    for row, v in zip(rows, values):
        if len(v) == width:
            arr[row, cols] = unpack_f32(v) if f32 else v


def _telemetry_series(robot: int, items: list[tuple[int, Telemetry]], to_t) -> TelemetrySeries:
    neighbors: list[int] = []
    for _, m in items:
        for j in m.neighbors:
            if j not in neighbors:
                neighbors.append(j)
    K, d = len(items), len(neighbors)
    per = {name: np.full((K, d), np.nan) for name in ("ranges", "bearings", "errors", "muhat")}
    estimates = np.zeros((K, d), dtype=bool)
    tracked = np.zeros((K, d), dtype=bool)
    suffixes = sorted({s for _, m in items for s in m.received})
    received = {s: np.zeros(K, dtype=np.int64) for s in suffixes}
    rows_by_neighbors: dict[tuple[int, ...], list[int]] = defaultdict(list)
    for row, (_, m) in enumerate(items):
        rows_by_neighbors[tuple(m.neighbors)].append(row)
        for s, count in m.received.items():
            received[s][row] = count
    for nbs, rows in rows_by_neighbors.items():  # usually one group: a robot keeps its neighbours
        cols = [neighbors.index(j) for j in nbs]
        group = [items[row][1] for row in rows]
        for name, arr in per.items():
            _fill_columns(arr, rows, cols, [getattr(m, name) for m in group], f32=True)
        _fill_columns(estimates, rows, cols, [m.estimates for m in group], f32=False)
        _fill_columns(tracked, rows, cols, [m.tracked for m in group], f32=False)
    log_ns = np.array([ns for ns, _ in items], dtype=np.int64)
    return TelemetrySeries(
        robot=robot,
        neighbors=neighbors,
        t=to_t(log_ns),
        log_time_ns=log_ns,
        stamp=_f([m.stamp for _, m in items]),
        seq=np.array([m.seq for _, m in items], dtype=np.int64),
        tick_period=_f([m.tick_period for _, m in items]),
        compute_time=_f([m.compute_time for _, m in items]),
        scan_seq=np.array([m.scan_seq for _, m in items], dtype=np.int64),
        scan_age=_f([m.scan_age for _, m in items]),
        ranges=per["ranges"],
        bearings=per["bearings"],
        errors=per["errors"],
        muhat=per["muhat"],
        estimates=estimates,
        tracked=tracked,
        scale=_f([m.scale for _, m in items]),
        vx=_f([m.vx for _, m in items]),
        vy=_f([m.vy for _, m in items]),
        operator_seq=np.array([m.operator_seq for _, m in items], dtype=np.int64),
        dropped=np.array([m.dropped for _, m in items], dtype=np.int64),
        received=received,
    )


MAX_PER_KEY = 100_000
"""Messages :func:`read_recording` keeps per key (topic) by default: 83 min of 20 Hz truth, 5.5 h
of one robot's 5 Hz telemetry. A key with more is decimated uniformly (see :class:`_Kept`)."""


class _Kept:
    """The messages kept of one key: every ``stride``-th one, ``stride`` doubling when full.

    So memory stays below ``cap`` messages per key however long or flooded the recording, the
    kept ones stay evenly spread over it, and a message that will not be kept is never decoded.
    """

    __slots__ = ("items", "stride", "seen")

    def __init__(self):
        self.items: list[tuple[int, object]] = []
        self.stride = 1
        self.seen = 0

    def wants(self) -> bool:
        """Count one more message of this key; True if it is to be decoded and kept."""
        self.seen += 1
        return (self.seen - 1) % self.stride == 0

    def add(self, log_ns: int, msg: object, cap: int) -> None:
        self.items.append((log_ns, msg))
        if len(self.items) >= cap:
            self.items = self.items[::2]
            self.stride *= 2


class RecordingBuilder:
    """A :class:`Recording` built from messages as they come, in the order they were recorded.

    :func:`read_recording` feeds it what it decodes from a file; the simulator feeds it what it
    records, so it reports on a run without reading the file back (same messages, same
    :class:`Recording`). Each key keeps at most ``max_per_key`` messages (see :class:`_Kept`);
    scans only with ``include_scans``; Foxglove channels (no Phalanx key) never.
    """

    def __init__(self, include_scans: bool = False, max_per_key: int = MAX_PER_KEY):
        if max_per_key < 2:
            raise InputError(f"max_per_key={max_per_key!r} must be at least 2 messages per key")
        self.include_scans = include_scans
        self.max_per_key = max_per_key
        self._kept: dict[str, _Kept] = {}
        self._counts: dict[str, int] = defaultdict(int)
        self._skip: dict[str, bool] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    def wants(self, topic: str, log_time_ns: int) -> bool:
        """Count one message of ``topic`` at ``log_time_ns`` [ns]; True if it is to be decoded and kept."""
        skip = self._skip.get(topic)
        if skip is None:
            skip = self._skip[topic] = _skipped(topic, self.include_scans)
        if skip:
            return False
        self._counts[topic] += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns
        k = self._kept.get(topic)
        if k is None:
            k = self._kept[topic] = _Kept()
        return k.wants()

    def keep(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Keep ``msg``, a message :meth:`wants` just counted."""
        self._kept[topic].add(log_time_ns, msg, self.max_per_key)

    def add(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Count and, unless decimated, keep one decoded message."""
        if self.wants(topic, log_time_ns):
            self.keep(topic, log_time_ns, msg)

    def build(
        self,
        path: str | Path,
        fleet: str = "",
        complete: bool = True,
        truncated: bool = False,
        problems: list[str] | None = None,
        segments: list[Path] | None = None,
    ) -> Recording:
        """The :class:`Recording` of everything added so far, ``path`` the file it was recorded to.

        ``fleet`` defaults to the fleet of the first Phalanx key; ``problems`` are what reading
        skipped (decimated keys are added to them).
        """
        problems = list(problems or [])
        decimated = {topic: k.stride for topic, k in self._kept.items() if k.stride > 1}
        for topic, stride in decimated.items():
            problems.append(
                f"{topic}: {self._counts[topic]} messages, every {stride}th kept (max_per_key={self.max_per_key})"
            )
        by_kind: dict[str, list] = defaultdict(list)
        for topic, k in self._kept.items():
            try:
                f, kind, robot = keys.parse(topic)
            except ValueError:
                problems.append(f"topic {topic!r} is outside the Phalanx key space; ignored")
                continue
            fleet = fleet or f
            items = sorted(k.items, key=lambda item: item[0])  # stable: equal log times keep their order
            by_kind[kind].extend((robot, ns, m) for ns, m in items)
        for kind in by_kind:
            by_kind[kind].sort(key=lambda item: item[1])
        return _assemble(
            Path(path),
            fleet,
            by_kind,
            dict(self._counts),
            self.start_ns or 0,
            self.end_ns or 0,
            complete,
            truncated,
            problems,
            decimated,
            list(segments) if segments is not None else [Path(path)],
        )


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
    paths = _existing(path)
    problems: list[str] = []
    metadata: dict[str, dict[str, str]] = {}
    complete, truncated = True, False
    decode = _Decodes(problems)
    for seg_path in paths:
        seg = _Segment(seg_path)
        for schema, channel, record in seg:
            topic = channel.topic
            t_ns = int(record.log_time)
            if not builder.wants(topic, t_ns):
                continue
            msg = decode(schema, channel, record)
            if msg is not None:
                builder.keep(topic, t_ns, msg)
        complete, truncated = complete and seg.complete, truncated or seg.truncated
        problems += _prefixed(seg, len(paths))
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
    return rec


def _assemble(
    path: Path,
    fleet: str,
    by_kind: dict[str, list],
    counts: dict[str, int],
    start_ns: int,
    end_ns: int,
    complete: bool,
    truncated: bool,
    problems: list[str],
    decimated: dict[str, int],
    paths: list[Path],
) -> Recording:
    """The :class:`Recording` from the kept messages, grouped by key kind and sorted by log time."""
    metas = [m for _, _, m in by_kind["world/meta"] if isinstance(m, WorldMeta)]
    scenario = None
    if metas:
        try:
            scenario = scenario_from_json(metas[-1].scenario_json)
        except Exception as exc:  # noqa: BLE001 - a scenario from another version of Phalanx: keep the data
            problems.append(f"the latest world/meta scenario could not be decoded ({exc}); scenario is None")
    truth_items = [(ns, m) for _, ns, m in by_kind["truth"] if isinstance(m, Truth)]
    truth = _truth_series(truth_items, scenario.n if scenario is not None else None, problems)

    if len(truth):
        offsets = np.sort(truth.log_time_ns - np.round(truth.t * 1e9).astype(np.int64))
        origin = int(offsets[(len(offsets) - 1) // 2])  # median in integer ns (float64 would round epoch times)
    else:
        origin = start_ns

    def to_t(log_ns):
        return (np.asarray(log_ns, dtype=np.int64) - origin) / 1e9

    per_robot: dict[str, dict[int, list]] = {k: defaultdict(list) for k in ("telemetry", "cmd", "op", "scan")}
    for kind in per_robot:
        for robot, ns, m in by_kind[kind]:
            per_robot[kind][robot].append((ns, m))

    telemetry = {r: _telemetry_series(r, items, to_t) for r, items in sorted(per_robot["telemetry"].items())}
    commands = {}
    for r, items in sorted(per_robot["cmd"].items()):
        ns = np.array([n for n, _ in items], dtype=np.int64)
        commands[r] = CommandSeries(
            robot=r,
            t=to_t(ns),
            log_time_ns=ns,
            stamp=_f([m.stamp for _, m in items]),
            seq=np.array([m.seq for _, m in items], dtype=np.int64),
            vx=_f([m.vx for _, m in items]),
            vy=_f([m.vy for _, m in items]),
        )
    operator = {}
    for r, items in sorted(per_robot["op"].items()):
        ns = np.array([n for n, _ in items], dtype=np.int64)
        msgs = [m for _, m in items]
        operator[r] = OperatorSeries(
            robot=r,
            t=to_t(ns),
            log_time_ns=ns,
            seq=np.array([m.seq for m in msgs], dtype=np.int64),
            scale=_f([m.scale for m in msgs]),
            scale_target=_f([m.scale_target for m in msgs]),
            scale_rate=_f([m.scale_rate for m in msgs]),
            labels=[m.label for m in msgs],
            messages=msgs,
        )
    scans = {r: [(float(to_t(ns)), m) for ns, m in items] for r, items in sorted(per_robot["scan"].items())}
    return Recording(
        path=path,
        fleet=fleet,
        scenario=scenario,
        time_origin_ns=origin,
        truth=truth,
        telemetry=telemetry,
        commands=commands,
        operator=operator,
        scans=scans,
        metas=metas,
        message_counts=counts,
        start_ns=start_ns,
        end_ns=end_ns,
        complete=complete,
        truncated=truncated,
        problems=problems,
        decimated=decimated,
        segments=paths,
    )
