"""Every message Phalanx sends, defined once.

Rules (see docs/WIRE.md for schema evolution):

- One frozen msgspec Struct per message, tagged, MessagePack on the wire.
- High-rate float arrays (scan ranges, truth positions, per-neighbour values) travel as raw
  little-endian float32 ``bytes``; use :func:`pack_f32` / :func:`unpack_f32`.
- Stamps are the *sender's own clock* [s]: the world's for ``Scan``/``Truth``, each agent's
  own (offset, skewed, jittery) clock for ``VelocityCommand``/``Telemetry``. No receiver may
  use another process's stamp for control.
- Robot ids are ``1..n``.
- Decoding goes through :class:`phalanx.wire.codec.Decoder`, which validates (finite values,
  array lengths, id matching the key) and never raises into a process loop.
"""

from __future__ import annotations

from typing import Union

import msgspec
import numpy as np
import numpy.typing as npt

F32 = np.dtype("<f4")


def pack_f32(values: npt.ArrayLike) -> bytes:
    """Raw little-endian float32 bytes of a float array."""
    return np.ascontiguousarray(values, dtype=F32).tobytes()


def unpack_f32(data: bytes) -> np.ndarray:
    """A float64 array from raw little-endian float32 bytes."""
    return np.frombuffer(data, dtype=F32).astype(np.float64)


class _Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag_field="type"):
    pass


class Scan(_Message, tag="scan", frozen=True):
    """One finished LIDAR sweep of robot ``robot``.

    Beam ``b`` points at ``angle_min + b * angle_increment`` [rad; sensor frame = robot body
    frame] and was taken at ``stamp - (beams - 1 - b) * sweep_period / beams`` [s; world clock].
    ``ranges`` float32 (beams,) [m]; ``0.0`` means no return (nothing within max range).
    """

    robot: int
    seq: int
    stamp: float
    angle_min: float
    angle_increment: float
    sweep_period: float
    ranges: bytes


class RangeBearing(_Message, tag="range_bearing", frozen=True):
    """The ``ideal`` sensor: robot ``robot``'s neighbours, identified, with range and bearing.

    ``neighbors`` robot ids; ``ranges`` float32 [m] (bias, scale error and noise applied);
    ``bearings`` float32 [rad; robot body frame] of each neighbour as seen from ``robot``.
    """

    robot: int
    seq: int
    stamp: float
    neighbors: list[int]
    ranges: bytes
    bearings: bytes


class VelocityCommand(_Message, tag="cmd", frozen=True):
    """Robot ``robot``'s velocity command (vx, vy) [m/s; robot body frame], stamped on its own clock."""

    robot: int
    seq: int
    stamp: float
    vx: float
    vy: float


class OperatorCommand(_Message, tag="op", frozen=True):
    """The operator's command for one robot: motion parameters and scale.

    ``neighbors`` robot ids, in the order of the sigma arrays (float32, one per neighbour) [m/s]:
    the robot uses ``sigma = sigma_translation + s * sigma_rotation + s' * sigma_scaling`` where
    ``s`` is its current scale and ``s'`` its scale rate. ``scale`` is the operator's current
    scale; the robot ramps it on its own clock at ``scale_rate`` [1/s] until ``scale_target``.
    ``seq`` grows with every new command (republished unchanged, it means "still in force").
    """

    robot: int
    seq: int
    neighbors: list[int]
    sigma_translation: bytes
    sigma_rotation: bytes
    sigma_scaling: bytes
    scale: float = 1.0
    scale_target: float = 1.0
    scale_rate: float = 0.0
    label: str = ""


class Telemetry(_Message, tag="telemetry", frozen=True):
    """What robot ``robot`` saw and did on one tick, stamped on its own clock.

    Per-neighbour float32 arrays follow ``neighbors`` (robot ids): ``ranges`` measured rho [m]
    (0 if not detected), ``bearings`` [rad; body frame], ``errors`` e_k as this robot sees it
    [m], ``muhat`` bias estimates [m] (0 where it does not estimate). ``estimates`` and
    ``tracked`` are per-neighbour flags. ``received`` counts messages by key suffix
    (``scan/3``, ``op/3``), ``dropped`` the malformed ones dropped so far.
    """

    robot: int
    seq: int
    stamp: float
    tick_period: float
    compute_time: float
    scan_seq: int
    scan_age: float
    neighbors: list[int]
    ranges: bytes
    bearings: bytes
    errors: bytes
    muhat: bytes
    estimates: list[bool]
    tracked: list[bool]
    scale: float
    vx: float
    vy: float
    operator_seq: int = -1
    received: dict[str, int] = {}
    dropped: int = 0


class Truth(_Message, tag="truth", frozen=True):
    """Ground truth for recording only: float32 ``positions`` (n*2) [m; world], ``headings`` (n,)
    [rad], ``velocities`` (n*2) [m/s; world], at ``stamp`` [s; world clock]."""

    stamp: float
    positions: bytes
    headings: bytes
    velocities: bytes
    dropped: int = 0


class WorldMeta(_Message, tag="world_meta", frozen=True):
    """What the world knows and no agent may: the resolved scenario as JSON (biases included).

    ``scenario_json`` is :class:`phalanx.scenario.Scenario` encoded with msgspec JSON. Sent for
    recording at start and periodically.
    """

    fleet: str
    stamp: float
    sensor: str
    scenario_json: str


ScanMessage = Union[Scan, RangeBearing]
Message = Union[Scan, RangeBearing, VelocityCommand, OperatorCommand, Telemetry, Truth, WorldMeta]
MESSAGE_TYPES = (Scan, RangeBearing, VelocityCommand, OperatorCommand, Telemetry, Truth, WorldMeta)

KIND_TYPES: dict[str, tuple[type, ...]] = {
    "scan": (Scan, RangeBearing),
    "cmd": (VelocityCommand,),
    "op": (OperatorCommand,),
    "telemetry": (Telemetry,),
    "truth": (Truth,),
    "world/meta": (WorldMeta,),
}
"""Which message types may travel on each key kind (``phalanx.wire.keys``; docs/WIRE.md)."""
