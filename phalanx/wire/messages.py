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

from typing import Annotated, Union

import msgspec
import numpy as np
import numpy.typing as npt

F32 = np.dtype("<f4")

SEQ_BITS = 53
"""Operator sequence numbers are serial numbers modulo ``2**SEQ_BITS`` (exact in a double, in
JSON and in an int64 column); new ones are seeded from the operator's millisecond clock."""
SEQ_MODULUS = 1 << SEQ_BITS
Seq = Annotated[int, msgspec.Meta(ge=0, lt=SEQ_MODULUS)]


def seq_newer(a: int, b: int | None) -> bool:
    """Whether serial number ``a`` is newer than ``b`` (RFC 1982 arithmetic modulo
    :data:`SEQ_MODULUS`): ``0 < (a - b) mod 2**53 < 2**52``. Nothing (``None``, or ``b < 0``)
    is older than anything, so a fleet never locks at the top of the range."""
    if b is None or b < 0:
        return True
    d = (int(a) - int(b)) % SEQ_MODULUS
    return 0 < d < SEQ_MODULUS // 2


def seq_after(*seqs: int) -> int:
    """The serial number newer than all of ``seqs`` by the least: a new operator command's
    ``seq`` is ``seq_after(clock_ms, newest heard)`` (wraps to 0 after ``2**53 - 1``)."""
    newest = None
    for s in seqs:
        if newest is None or seq_newer(s, newest):
            newest = s
    return 0 if newest is None else (int(newest) + 1) % SEQ_MODULUS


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
    ``seq`` grows with every new command, as a serial number modulo ``2**53`` (:func:`seq_newer`);
    republished unchanged, it means "still in force" and renews the robot's lease on it
    (the dead-man: a robot that hears nothing for its lease drops sigma to zero).
    """

    robot: int
    seq: Seq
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

    The operator command: ``operator_seq`` is the seq in force (-1 before any); ``operator_state``
    ``none`` (nothing accepted yet), ``active`` (held under a live lease) or ``lapsed`` (its lease
    ran out: sigma is zero, the shape is held); ``operator_refused`` counts operator samples not
    taken, by reason (``mismatch``: built for another fleet or robot; a decoder reason such as
    ``non_finite`` or ``schema``: malformed); ``operator_clamped`` counts accepted commands cut
    down to the robot's limits.

    ``seq`` is that of the tick's velocity command; a tick can send more commands after it (a
    friction pulse's start and stop), so gaps in ``seq`` are no lost telemetry. ``tick`` counts
    the agent's ticks (0, 1, 2, ...; -1 from an agent that does not count them): a gap in it is a
    lost message. ``tick_jitter`` [s; own clock] is how far the robot's tick schedule put this
    tick from its nominal time (its jitter draw, :mod:`phalanx.seeding`): the same sequence for
    the same seed in ``phalanx sim`` and ``phalanx up``. ``links`` is the state of each device
    link of the agent's port (docs/ROBOTS.md): ``{"lidar": "ok", "motor": "lost"}``, ``ok``,
    ``waiting`` (not heard yet) or ``lost``; empty on the Phalanx world's port. While a link is
    ``lost`` the agent commands zero velocity.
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
    operator_seq: Annotated[int, msgspec.Meta(ge=-1, lt=SEQ_MODULUS)] = -1
    received: dict[str, int] = {}
    dropped: int = 0
    operator_state: str = "none"
    operator_refused: dict[str, int] = {}
    operator_clamped: int = 0
    tick: Annotated[int, msgspec.Meta(ge=-1)] = -1
    tick_jitter: float = 0.0
    links: dict[str, str] = {}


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

    ``scenario_json`` is :class:`phalanx.scenario.schema.Scenario` encoded with msgspec JSON. Sent for
    recording at start and periodically.
    """

    fleet: str
    stamp: float
    sensor: str
    scenario_json: str


class FleetShape(_Message, frozen=True, tag="fleet_shape"):
    """What the operator may know of the running fleet: the desired shape, no truth.

    Published by the world (the only publisher of ``world/*``) on ``world/shape``, built from the
    resolved scenario's shape fields only (never poses, headings, biases or clocks), so the
    operator's credentials need only this key (it may not subscribe ``world/meta``).
    ``robots`` ids; ``edges`` (tail, head) ids; ``shape`` float32 (n*2) [m; shape frame];
    ``distances`` float32 (m,) [m] at scale 1; ``limits`` the scenario's ``[limits]`` (field name
    -> value, units in the names).
    """

    fleet: str
    stamp: float
    sensor: str
    robots: list[int]
    edges: list[tuple[int, int]]
    shape: bytes
    distances: bytes
    limits: dict[str, float] = {}
    source: str = ""


ScanMessage = Union[Scan, RangeBearing]
Message = Union[Scan, RangeBearing, VelocityCommand, OperatorCommand, Telemetry, Truth, WorldMeta, FleetShape]
MESSAGE_TYPES = (Scan, RangeBearing, VelocityCommand, OperatorCommand, Telemetry, Truth, WorldMeta, FleetShape)

KIND_TYPES: dict[str, tuple[type, ...]] = {
    "scan": (Scan, RangeBearing),
    "cmd": (VelocityCommand,),
    "op": (OperatorCommand,),
    "telemetry": (Telemetry,),
    "truth": (Truth,),
    "world/meta": (WorldMeta,),
    "world/shape": (FleetShape,),
}
"""Which message types may travel on each key kind (``phalanx.wire.keys``; docs/WIRE.md)."""
