"""A recording as arrays: :class:`Recording` and its series (truth, and per robot telemetry,
velocity commands, operator commands). How they are built from messages is
:mod:`phalanx.recording.builder`; the time axis is described in :mod:`phalanx.recording.reader`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from phalanx.errors import InputError
from phalanx.scenario.schema import Scenario
from phalanx.wire.messages import OperatorCommand, RangeBearing, Scan, WorldMeta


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
        return np.asarray(np.linalg.norm(self.velocities, axis=2), dtype=float)

    @property
    def centroids(self) -> np.ndarray:
        """Centroid of the fleet (T, 2) [m; world frame]."""
        return np.asarray(self.positions.mean(axis=1), dtype=float)


@dataclass(frozen=True, eq=False)
class TelemetrySeries:
    """Robot ``robot``'s telemetry, one row per tick, in log-time order.

    Per-neighbour arrays are (K, len(neighbors)), columns in ``neighbors`` order (robot ids):
    ``ranges`` measured rho [m], ``bearings`` [rad; body frame], ``errors`` e_k as this robot sees
    them [m], ``muhat`` [m]; NaN where a tick did not report that neighbour. ``estimates`` and
    ``tracked`` are booleans (False where not reported). Per-tick arrays (K,): ``t`` [s; world
    clock via log time], ``log_time_ns`` [ns], ``stamp`` [s; the robot's own clock], ``seq``,
    ``tick_period`` [s; own clock], ``compute_time`` [s], ``scan_seq``, ``scan_age`` [s],
    ``scale``, ``vx``, ``vy`` [m/s; body frame], ``operator_seq``, ``dropped``, ``tick`` (the
    agent's tick count, -1 from one that does not count); ``received`` maps a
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
    tick: np.ndarray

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
    recovered: dict[str, str] | None = None
    """The ``phalanx.recovered`` metadata of a file ``phalanx recover`` wrote (the file it came
    from, whether that file's writer had finished, the bytes of a torn tail lost, the messages
    copied); None for a file as its writer left it."""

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

    def to_t(self, log_time_ns: ArrayLike) -> np.ndarray:
        """Log times [ns] as times on the recording's axis [s; world clock]."""
        return (np.asarray(log_time_ns, dtype=np.int64) - self.time_origin_ns) / 1e9
