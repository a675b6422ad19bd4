"""What an agent is given, as numpy arrays: the transport decodes, the agent never sees bytes.

:func:`scan_input` and :func:`operator_input` turn validated wire messages
(:mod:`phalanx.wire.messages`, decoded by :mod:`phalanx.wire.codec`) into these. Field names
follow the messages; arrays are read-only views of the message's float32 data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phalanx.wire.messages import F32, OperatorCommand, RangeBearing, Scan


@dataclass(frozen=True, eq=False)
class LidarSweep:
    """One finished LIDAR sweep: beam ``b`` points at ``angle_min + b * angle_increment`` [rad;
    body frame]; ``ranges`` (beams,) float32 [m], 0 where nothing returned."""

    robot: int
    seq: int
    angle_min: float
    angle_increment: float
    sweep_period: float
    ranges: np.ndarray


@dataclass(frozen=True, eq=False)
class RangeBearingReading:
    """The ideal sensor's reading: ``ranges`` [m] and ``bearings`` [rad; body frame] (k,) of the
    identified ``neighbors`` (robot ids)."""

    robot: int
    seq: int
    neighbors: tuple[int, ...]
    ranges: np.ndarray
    bearings: np.ndarray


ScanInput = LidarSweep | RangeBearingReading


@dataclass(frozen=True, eq=False)
class OperatorInput:
    """One operator command for this robot: sigma bases (k,) [m/s] in ``neighbors`` order and the
    scale ramp (``scale`` now, toward ``scale_target`` at ``scale_rate`` [1/s])."""

    robot: int
    seq: int
    neighbors: tuple[int, ...]
    translation: np.ndarray
    rotation: np.ndarray
    scaling: np.ndarray
    scale: float
    scale_target: float
    scale_rate: float
    label: str


def _f32(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=F32)


def scan_input(msg: Scan | RangeBearing) -> ScanInput:
    """The agent's view of a decoded scan message."""
    if isinstance(msg, RangeBearing):
        return RangeBearingReading(msg.robot, msg.seq, tuple(msg.neighbors), _f32(msg.ranges), _f32(msg.bearings))
    return LidarSweep(msg.robot, msg.seq, msg.angle_min, msg.angle_increment, msg.sweep_period, _f32(msg.ranges))


def operator_input(msg: OperatorCommand) -> OperatorInput:
    """The agent's view of a decoded operator command."""
    return OperatorInput(
        robot=msg.robot,
        seq=msg.seq,
        neighbors=tuple(msg.neighbors),
        translation=_f32(msg.sigma_translation).astype(float),
        rotation=_f32(msg.sigma_rotation).astype(float),
        scaling=_f32(msg.sigma_scaling).astype(float),
        scale=msg.scale,
        scale_target=msg.scale_target,
        scale_rate=msg.scale_rate,
        label=msg.label,
    )


LINK_OK = "ok"
"""A device link that delivers (a scan within its timeout, a motor acknowledgement)."""
LINK_WAITING = "waiting"
"""A device link not heard from since the port opened."""
LINK_LOST = "lost"
"""A device link that went quiet, failed or was unplugged: the agent commands zero velocity."""
