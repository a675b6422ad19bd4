"""Foxglove channels in a recording: what Foxglove's 3D, Log and Plot panels can draw.

Beside Phalanx's own JSON channels (one per Zenoh key), a recording carries channels with
Foxglove's well-known schemas, taken from the ``foxglove-sdk`` package (``foxglove.messages``:
protobuf, each class's ``get_schema()`` is the published ``FileDescriptorSet``):

| topic | schema | from |
|---|---|---|
| ``/phalanx/<fleet>/tf`` | ``foxglove.FrameTransforms`` | ``Truth``: ``world`` -> ``robot_<id>`` (position, heading) |
| ``/phalanx/<fleet>/poses`` | ``foxglove.PosesInFrame`` | ``Truth``: every robot's pose in ``world`` |
| ``/phalanx/<fleet>/formation`` | ``foxglove.SceneUpdate`` | ``Truth`` (at most ``SCENE_RATE_HZ``): chassis, LIDAR housings, ids, edges coloured by their true error, the desired shape fitted to the robots, obstacles |
| ``/phalanx/<fleet>/scan/<id>`` | ``foxglove.LaserScan`` | ``Scan`` (in ``robot_<id>``), when scans are recorded |
| ``/phalanx/<fleet>/log`` | ``foxglove.Log`` | the world's scenario, each new operator command, a robot losing or regaining a neighbour |

Topics start with ``/`` and are no Zenoh key (``phalanx.wire.keys.parse`` rejects them), so
Phalanx's reader skips them. Every Foxglove message's ``timestamp`` is its log time.
:class:`FoxgloveChannels` registers its schemas and channels on the MCAP writer the first
time it needs them; :func:`convert` is the pure part (message in, Foxglove messages out).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
from foxglove import messages as fg
from mcap.writer import Writer

from phalanx.core.shapes import fit_shape
from phalanx.scenario.schema import CircleObstacle, RectangleObstacle, Scenario, WallObstacle, scenario_from_json
from phalanx.wire.messages import OperatorCommand, Scan, Telemetry, Truth, WorldMeta, unpack_f32

FoxgloveMessage = fg.FrameTransforms | fg.PosesInFrame | fg.SceneUpdate | fg.LaserScan | fg.Log
"""The Foxglove messages a recording carries."""

SCENE_RATE_HZ = 10.0
"""The formation scene is written at most this often [Hz of log time] (truth comes at 20 Hz)."""

WORLD_FRAME = "world"
ERROR_RED_M = 0.06
"""An edge is drawn fully red at this true error [m] (green at 0, yellow half-way), as in the cockpit."""


def topic(fleet: str, name: str) -> str:
    """A Foxglove topic of fleet ``fleet``: ``/phalanx/<fleet>/<name>``."""
    return f"/phalanx/{fleet}/{name}"


def robot_frame(robot: int) -> str:
    return f"robot_{robot}"


def _stamp(log_time_ns: int) -> fg.Timestamp:
    return fg.Timestamp(sec=int(log_time_ns // 1_000_000_000), nsec=int(log_time_ns % 1_000_000_000))


def _yaw(theta: float) -> fg.Quaternion:
    return fg.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float, y: float, z: float = 0.0, theta: float = 0.0) -> fg.Pose:
    return fg.Pose(position=fg.Vector3(x=float(x), y=float(y), z=float(z)), orientation=_yaw(theta))


def error_color(err: float, alpha: float = 1.0) -> fg.Color:
    """Green (0) through yellow to red (:data:`ERROR_RED_M`), the cockpit's colours."""
    g, y, r = (63, 185, 80), (227, 179, 65), (248, 81, 73)
    a = min(abs(err) / ERROR_RED_M, 1.0)
    p, q, t = (g, y, a * 2) if a < 0.5 else (y, r, (a - 0.5) * 2)
    c = [(u + (v - u) * t) / 255.0 for u, v in zip(p, q)]
    return fg.Color(r=c[0], g=c[1], b=c[2], a=alpha)


def _fit(positions: np.ndarray, shape: np.ndarray) -> np.ndarray:
    return fit_shape(positions, shape)[0]


class _SceneParts:
    """What a scenario's scene draws the same every time: colours, sizes, edges, the shape, obstacles."""

    def __init__(self, s: Scenario):
        body = s.world.body
        self.ids = [r.id for r in s.robots]
        self.id_text = [str(i) for i in self.ids]
        self.offset = body.chassis_offset_m
        self.chassis_color = fg.Color(r=0.2, g=0.25, b=0.33, a=0.9)
        self.chassis_size = fg.Vector3(x=body.chassis_length_m, y=body.chassis_width_m, z=0.2)
        d = 2 * body.sensor_radius_m
        self.housing_size = fg.Vector3(x=d, y=d, z=0.1)
        self.housing_color = fg.Color(r=0.35, g=0.65, b=1.0, a=1.0)
        self.white = fg.Color(r=1.0, g=1.0, b=1.0, a=1.0)
        self.ghost_color = fg.Color(r=0.6, g=0.6, b=0.6, a=0.6)
        self.level = fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self.edge_pose = _pose(0.0, 0.0, 0.3)
        self.ghost_pose = _pose(0.0, 0.0, 0.29)
        self.edges = [(a - 1, b - 1, float(dist)) for (a, b), dist in zip(s.edges, s.distances_m)]
        self.shape = s.shape_positions()
        self.obstacles = _obstacles(s)


class FoxgloveState:
    """What the conversions remember between messages: the scenario, last scene time, log dedup."""

    def __init__(self) -> None:
        self.scenario: Scenario | None = None
        self.parts: _SceneParts | None = None
        self.meta_json: str | None = None
        self.last_scene_ns: int | None = None
        self.scale = 1.0
        self.op_seq: int | None = None
        self.tracked: dict[int, tuple[bool, ...]] = {}
        self.frames: dict[int, str] = {}


def convert(state: FoxgloveState, fleet: str, msg: object, log_time_ns: int) -> Iterator[tuple[str, FoxgloveMessage]]:  # noqa: C901 - a dispatch on the message type, one short branch per Foxglove channel
    """The Foxglove messages ``(topic, message)`` for one Phalanx message at ``log_time_ns``."""
    ts = _stamp(log_time_ns)
    if isinstance(msg, WorldMeta):
        if msg.scenario_json != state.meta_json:
            state.meta_json = msg.scenario_json
            try:
                state.scenario = scenario_from_json(msg.scenario_json)
                state.parts = _SceneParts(state.scenario)
            except Exception:  # noqa: BLE001 - a bad meta leaves the scene undrawn, the recording goes on
                state.scenario = state.parts = None
            s = state.scenario
            text = f"world: fleet={msg.fleet} sensor={msg.sensor}" + (
                f" robots={s.n} shape={s.shape_name} edges={len(s.edges)} seed={s.seed}"
                if s
                else " (scenario unreadable)"
            )
            yield topic(fleet, "log"), fg.Log(timestamp=ts, level=fg.LogLevel.Info, message=text, name="world")
    elif isinstance(msg, Truth):
        p = unpack_f32(msg.positions).reshape(-1, 2)
        xs, ys = p[:, 0].tolist(), p[:, 1].tolist()
        hs = unpack_f32(msg.headings).tolist()
        parts = state.parts
        ids = parts.ids if parts is not None and len(parts.ids) == len(p) else list(range(1, len(p) + 1))
        frames = [state.frames.get(rid) or state.frames.setdefault(rid, robot_frame(rid)) for rid in ids]
        origins = [fg.Vector3(x=x, y=y, z=0.0) for x, y in zip(xs, ys)]
        turns = [_yaw(th) for th in hs]
        yield (
            topic(fleet, "tf"),
            fg.FrameTransforms(
                transforms=[
                    fg.FrameTransform(
                        timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id=f, translation=o, rotation=q
                    )
                    for f, o, q in zip(frames, origins, turns)
                ]
            ),
        )
        yield (
            topic(fleet, "poses"),
            fg.PosesInFrame(
                timestamp=ts,
                frame_id=WORLD_FRAME,
                poses=[fg.Pose(position=o, orientation=q) for o, q in zip(origins, turns)],
            ),
        )
        due = state.last_scene_ns is None or log_time_ns - state.last_scene_ns >= 1e9 / SCENE_RATE_HZ
        if parts is not None and len(parts.ids) == len(p) and due:
            state.last_scene_ns = log_time_ns
            yield topic(fleet, "formation"), _scene(parts, p, xs, ys, hs, turns, state.scale, ts)
    elif isinstance(msg, Telemetry):
        state.scale = float(msg.scale)
        tracked = tuple(bool(t) for t in msg.tracked)
        before = state.tracked.get(msg.robot)
        state.tracked[msg.robot] = tracked
        if before is not None and before != tracked and len(before) == len(tracked):
            for nb, was, now in zip(msg.neighbors, before, tracked):
                if was != now:
                    yield (
                        topic(fleet, "log"),
                        fg.Log(
                            timestamp=ts,
                            level=fg.LogLevel.Info if now else fg.LogLevel.Warning,
                            name=f"agent-{msg.robot}",
                            message=f"robot {msg.robot} {'tracks' if now else 'lost'} neighbour {nb}",
                        ),
                    )
    elif isinstance(msg, OperatorCommand):
        if msg.seq != state.op_seq:
            state.op_seq = msg.seq
            yield (
                topic(fleet, "log"),
                fg.Log(
                    timestamp=ts,
                    level=fg.LogLevel.Info,
                    name="operator",
                    message=f"operator: {msg.label or 'command'} seq={msg.seq} scale={msg.scale:g}"
                    f" -> {msg.scale_target:g}",
                ),
            )
    elif isinstance(msg, Scan):
        r = unpack_f32(msg.ranges)
        r = np.where(r > 0, r, np.inf)  # 0 = no return
        yield (
            topic(fleet, f"scan/{msg.robot}"),
            fg.LaserScan(
                timestamp=ts,
                frame_id=robot_frame(msg.robot),
                pose=_pose(0.0, 0.0),
                start_angle=float(msg.angle_min),
                end_angle=float(msg.angle_min + msg.angle_increment * (len(r) - 1)),
                ranges=[float(v) for v in r],
                intensities=[],
            ),
        )


def _scene(
    parts: _SceneParts,
    p: np.ndarray,
    xs: list[float],
    ys: list[float],
    hs: list[float],
    turns: list[fg.Quaternion],
    scale: float,
    ts: fg.Timestamp,
) -> fg.SceneUpdate:
    """The formation now: robots, edges coloured by true error, the fitted desired shape, obstacles.

    ``p`` (n, 2) positions [m; world frame], also as ``xs``, ``ys`` lists; ``hs`` headings [rad]
    and ``turns`` their quaternions; ``scale`` the commanded scale.
    """
    off = parts.offset
    cubes = [
        fg.CubePrimitive(
            pose=fg.Pose(position=fg.Vector3(x=x - off * math.cos(th), y=y - off * math.sin(th), z=0.1), orientation=q),
            color=parts.chassis_color,
            size=parts.chassis_size,
        )
        for x, y, th, q in zip(xs, ys, hs, turns)
    ]
    cylinders = [
        fg.CylinderPrimitive(
            pose=fg.Pose(position=fg.Vector3(x=x, y=y, z=0.25), orientation=parts.level),
            size=parts.housing_size,
            bottom_scale=1.0,
            top_scale=1.0,
            color=parts.housing_color,
        )
        for x, y in zip(xs, ys)
    ]
    texts = [
        fg.TextPrimitive(
            pose=fg.Pose(position=fg.Vector3(x=x, y=y, z=0.45), orientation=parts.level),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=parts.white,
            text=label,
        )
        for x, y, label in zip(xs, ys, parts.id_text)
    ]
    lines = [
        fg.LinePrimitive(
            type=fg.LinePrimitiveLineType.LineList,
            pose=parts.edge_pose,
            thickness=0.025,
            scale_invariant=False,
            color=error_color(math.hypot(xs[a] - xs[b], ys[a] - ys[b]) - dist * scale),
            points=[fg.Point3(x=xs[a], y=ys[a], z=0.0), fg.Point3(x=xs[b], y=ys[b], z=0.0)],
        )
        for a, b, dist in parts.edges
    ]
    ghost = _fit(p, parts.shape * scale)
    gx, gy = ghost[:, 0].tolist(), ghost[:, 1].tolist()
    ghost_pts = []
    for a, b, _ in parts.edges:
        ghost_pts += [fg.Point3(x=gx[a], y=gy[a], z=0.0), fg.Point3(x=gx[b], y=gy[b], z=0.0)]
    entities = [
        fg.SceneEntity(
            timestamp=ts,
            frame_id=WORLD_FRAME,
            id="robots",
            frame_locked=False,
            cubes=cubes,
            cylinders=cylinders,
            texts=texts,
        ),
        fg.SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id="edges", frame_locked=False, lines=lines),
        fg.SceneEntity(
            timestamp=ts,
            frame_id=WORLD_FRAME,
            id="desired_shape",
            frame_locked=False,
            lines=[
                fg.LinePrimitive(
                    type=fg.LinePrimitiveLineType.LineList,
                    pose=parts.ghost_pose,
                    thickness=2.0,
                    scale_invariant=True,
                    color=parts.ghost_color,
                    points=ghost_pts,
                )
            ],
        ),
    ]
    if parts.obstacles is not None:
        entities.append(
            fg.SceneEntity(timestamp=ts, frame_id=WORLD_FRAME, id="obstacles", frame_locked=False, **parts.obstacles)
        )
    return fg.SceneUpdate(entities=entities)


def _obstacles(s: Scenario) -> dict[str, Any] | None:
    if not s.obstacles:
        return None
    grey = fg.Color(r=0.45, g=0.47, b=0.52, a=1.0)
    cubes, cylinders, lines = [], [], []
    for o in s.obstacles:
        if isinstance(o, CircleObstacle):
            d = 2 * o.radius_m
            cylinders.append(
                fg.CylinderPrimitive(
                    pose=_pose(*o.center_m, 0.25),
                    size=fg.Vector3(x=d, y=d, z=0.5),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=grey,
                )
            )
        elif isinstance(o, RectangleObstacle):
            cubes.append(
                fg.CubePrimitive(
                    pose=_pose(*o.center_m, 0.25, math.radians(o.angle_deg)),
                    color=grey,
                    size=fg.Vector3(x=o.size_m[0], y=o.size_m[1], z=0.5),
                )
            )
        elif isinstance(o, WallObstacle):
            lines.append(
                fg.LinePrimitive(
                    type=fg.LinePrimitiveLineType.LineList,
                    pose=_pose(0.0, 0.0, 0.0),
                    thickness=0.05,
                    scale_invariant=False,
                    color=grey,
                    points=[
                        fg.Point3(x=o.start_m[0], y=o.start_m[1], z=0.25),
                        fg.Point3(x=o.end_m[0], y=o.end_m[1], z=0.25),
                    ],
                )
            )
    return {"cubes": cubes, "cylinders": cylinders, "lines": lines}


class FoxgloveChannels:
    """Writes the Foxglove channels of fleet ``fleet`` on an ``mcap.writer.Writer``.

    ``write(key, msg, log_time_ns)`` is called with every Phalanx message the recording keeps;
    ``include_scans`` False writes no LaserScan.
    """

    def __init__(self, writer: Writer, fleet: str, include_scans: bool = True):
        self.writer = writer
        self.fleet = fleet
        self.include_scans = include_scans
        self.state = FoxgloveState()
        self._schemas: dict[type, int] = {}
        self._channels: dict[str, int] = {}
        self.written = 0

    def _channel(self, name: str, message: FoxgloveMessage) -> int:
        cid = self._channels.get(name)
        if cid is None:
            cls = type(message)
            sid = self._schemas.get(cls)
            if sid is None:
                schema = cls.get_schema()
                sid = self.writer.register_schema(name=schema.name, encoding=schema.encoding, data=bytes(schema.data))
                self._schemas[cls] = sid
            cid = self.writer.register_channel(topic=name, message_encoding="protobuf", schema_id=sid)
            self._channels[name] = cid
        return cid

    def write(self, key: str, msg: object, log_time_ns: int) -> None:
        if isinstance(msg, Scan) and not self.include_scans:
            return
        for name, message in convert(self.state, self.fleet, msg, log_time_ns):
            self.writer.add_message(
                channel_id=self._channel(name, message),
                log_time=log_time_ns,
                publish_time=log_time_ns,
                sequence=0,
                data=message.encode(),
            )
            self.written += 1
