"""A :class:`~phalanx.recording.model.Recording` built from messages as they come: each key's
messages kept (decimated uniformly beyond a cap), then grouped into arrays on the recording's
time axis (:mod:`phalanx.recording.reader` describes it)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phalanx.errors import InputError
from phalanx.recording.model import CommandSeries, OperatorSeries, Recording, TelemetrySeries, TruthSeries
from phalanx.recording.segment_io import skipped_topic
from phalanx.scenario.schema import scenario_from_json
from phalanx.wire import keys
from phalanx.wire.messages import Telemetry, Truth, WorldMeta, unpack_f32


def _f(values: ArrayLike) -> np.ndarray:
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


def _fill_columns(arr: np.ndarray, rows: list[int], cols: list[int], values: list[Any], f32: bool) -> None:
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


def _telemetry_series(
    robot: int, items: list[tuple[int, Telemetry]], to_t: Callable[[ArrayLike], np.ndarray]
) -> TelemetrySeries:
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
        tick=np.array([m.tick for _, m in items], dtype=np.int64),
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

    def __init__(self) -> None:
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
            skip = self._skip[topic] = skipped_topic(topic, self.include_scans)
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
        by_kind: dict[str, list[tuple[int | None, int, object]]] = defaultdict(list)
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


def _assemble(
    path: Path,
    fleet: str,
    by_kind: dict[str, list[tuple[int | None, int, object]]],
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

    origin = time_origin_ns(truth.log_time_ns, truth.t, start_ns)

    def to_t(log_ns: ArrayLike) -> np.ndarray:
        return (np.asarray(log_ns, dtype=np.int64) - origin) / 1e9

    per_robot: dict[str, dict[int, list[tuple[int, Any]]]] = {
        k: defaultdict(list) for k in ("telemetry", "cmd", "op", "scan")
    }
    for kind in per_robot:
        for robot, ns, m in by_kind[kind]:
            if robot is not None:  # per-robot kinds always carry their robot's id
                per_robot[kind][robot].append((ns, m))

    telemetry = {r: _telemetry_series(r, items, to_t) for r, items in sorted(per_robot["telemetry"].items())}
    commands = {}
    for r, items in sorted(per_robot["cmd"].items()):
        cmd_ns = np.array([n for n, _ in items], dtype=np.int64)
        commands[r] = CommandSeries(
            robot=r,
            t=to_t(cmd_ns),
            log_time_ns=cmd_ns,
            stamp=_f([m.stamp for _, m in items]),
            seq=np.array([m.seq for _, m in items], dtype=np.int64),
            vx=_f([m.vx for _, m in items]),
            vy=_f([m.vy for _, m in items]),
        )
    operator = {}
    for r, items in sorted(per_robot["op"].items()):
        op_ns = np.array([n for n, _ in items], dtype=np.int64)
        msgs = [m for _, m in items]
        operator[r] = OperatorSeries(
            robot=r,
            t=to_t(op_ns),
            log_time_ns=op_ns,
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


def time_origin_ns(log_time_ns: ArrayLike, stamps_s: ArrayLike, start_ns: int) -> int:
    """The recording's time origin [ns; log time]: the (lower) median of ``log_time_ns - stamp``
    over the truth samples (log times [ns] and their world-clock stamps [s]), so ``t = (log_time
    - origin) / 1e9`` is world time; ``start_ns`` (the first log time) when there is no truth."""
    log_ns = np.asarray(log_time_ns, dtype=np.int64)
    if not len(log_ns):
        return int(start_ns)
    offsets = np.sort(log_ns - np.round(np.asarray(stamps_s, dtype=float) * 1e9).astype(np.int64))
    return int(offsets[(len(offsets) - 1) // 2])  # median in integer ns (float64 would round epoch times)
