"""A Phalanx recording as a ROS 2 bag: rosbag2's MCAP storage, CDR with ros2msg schemas.

``phalanx export RUN.mcap --ros2 OUT.mcap`` (:func:`export_ros2`). Robot K's messages go where
a ROS 2 robot's would, in the frames the world's ROS 2 stand-in uses (``world``,
``robotK/base_link``), stamped with the recording's log time:

==============================  ==================================  ================================
topic                           type                                from
==============================  ==================================  ================================
``/robotK/scan``                ``sensor_msgs/msg/LaserScan``        ``scan/K`` (the lidar sensor)
``/robotK/cmd_vel``             ``geometry_msgs/msg/Twist``          ``cmd/K``
``/robotK/odom``                ``nav_msgs/msg/Odometry``            ``truth`` (pose in ``world``)
``/tf``                         ``tf2_msgs/msg/TFMessage``           ``truth`` (``world`` -> robots)
``/formation/poses``            ``geometry_msgs/msg/PoseArray``      ``truth``: the robots, id order
``/formation/desired``          ``geometry_msgs/msg/PolygonStamped``  ``world/shape`` (shape frame)
``/robotK/muhat``               ``std_msgs/msg/Float64MultiArray``   ``telemetry/K``: bias estimates
                                                                    [m], one per neighbour
==============================  ==================================  ================================

The ideal sensor's range-bearing readings have no standard message and are left out (counted).
"""

from __future__ import annotations

import shutil
import tempfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer

from phalanx.errors import InputError
from phalanx.recording.segment_io import stream_messages
from phalanx.ros2 import messages as m
from phalanx.scenario.schema import scenario_from_json
from phalanx.wire import keys
from phalanx.wire.messages import (
    FleetShape,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    VelocityCommand,
    WorldMeta,
    unpack_f32,
)

WORLD_FRAME = "world"
DEFAULT_RANGE_MAX_M = 12.0


def base_frame(robot: int) -> str:
    return f"robot{robot}/base_link"


@dataclass
class ExportResult:
    """What went into the bag: messages per ROS 2 topic, and what was left out and why."""

    path: Path
    written: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)

    def line(self) -> str:
        total = sum(self.written.values())
        left = ", ".join(f"{n} {why}" for why, n in sorted(self.skipped.items())) or "none"
        return f"exported {total} messages on {len(self.written)} topics to {self.path} (left out: {left})"


def _t(log_time_ns: int) -> float:
    return log_time_ns * 1e-9


class _Bag:
    def __init__(self, writer: Writer, result: ExportResult):
        self._writer = writer
        self._connections: dict[str, Any] = {}
        self.result = result

    def write(self, topic: str, msg: Any, log_time_ns: int) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msg.__msgtype__, typestore=m.TYPESTORE)
            self._connections[topic] = conn
        self._writer.write(conn, log_time_ns, m.encode(msg))
        self.result.written[topic] += 1


def _range_max(source: Path) -> float:
    for rec in stream_messages(source, include_scans=False):
        if isinstance(rec.message, WorldMeta):
            return float(scenario_from_json(rec.message.scenario_json).world.lidar.max_range_m)
    return DEFAULT_RANGE_MAX_M


def _convert(bag: _Bag, topic: str, t_ns: int, msg: object, range_max: float) -> None:
    kind = keys.parse(topic)[1]
    t = _t(t_ns)
    if isinstance(msg, Scan):
        ranges = unpack_f32(msg.ranges)
        laser = m.laser_scan(
            t, base_frame(msg.robot), msg.angle_min, msg.angle_increment, msg.sweep_period, ranges, 0.0, range_max
        )
        bag.write(f"/robot{msg.robot}/scan", laser, t_ns)
    elif isinstance(msg, RangeBearing):
        bag.result.skipped["range-bearing readings (no standard message)"] += 1
    elif isinstance(msg, VelocityCommand):
        bag.write(f"/robot{msg.robot}/cmd_vel", m.twist(msg.vx, msg.vy), t_ns)
    elif isinstance(msg, Truth):
        pos = unpack_f32(msg.positions).reshape(-1, 2)
        yaw = unpack_f32(msg.headings)
        vel = unpack_f32(msg.velocities).reshape(-1, 2)
        poses = []
        for i in range(len(yaw)):
            k = i + 1
            x, y, h = float(pos[i, 0]), float(pos[i, 1]), float(yaw[i])
            bag.write(
                f"/robot{k}/odom",
                m.odometry(t, WORLD_FRAME, base_frame(k), x, y, h, (float(vel[i, 0]), float(vel[i, 1]))),
                t_ns,
            )
            poses.append((base_frame(k), x, y, h))
        bag.write("/tf", m.transforms(t, WORLD_FRAME, poses), t_ns)
        bag.write("/formation/poses", m.pose_array(t, WORLD_FRAME, [(x, y, h) for _, x, y, h in poses]), t_ns)
    elif isinstance(msg, FleetShape):
        shape = unpack_f32(msg.shape).reshape(-1, 2)
        bag.write("/formation/desired", m.polygon(t, "shape", shape), t_ns)
    elif isinstance(msg, Telemetry):
        bag.write(f"/robot{msg.robot}/muhat", m.float64_array(unpack_f32(msg.muhat), "neighbors", msg.neighbors), t_ns)
    else:
        bag.result.skipped[f"{kind} messages"] += 1


def export_ros2(source: str | Path, out: str | Path, *, force: bool = False) -> ExportResult:
    """Write ``source`` (a Phalanx recording, its later segments too) as a ROS 2 bag at ``out``.

    ``out`` ending in ``.mcap``: one rosbag2 MCAP file (rosbags and Foxglove open it as it is);
    any other path: a rosbag2 directory (``metadata.yaml`` and ``<name>.mcap``), what ``ros2 bag
    play`` takes.
    """
    source, out = Path(source), Path(out)
    if not source.exists():
        raise InputError(f"{source}: no such recording; give the .mcap file phalanx sim or phalanx up wrote")
    if out.exists():
        if not force:
            raise InputError(f"{out} exists; pass --force to replace it, or choose another path")
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    range_max = _range_max(source)
    single = out.suffix == ".mcap"
    work = Path(tempfile.mkdtemp(prefix=".export-", dir=out.parent if out.parent.exists() else None))
    bag_dir = work / (out.stem if single else out.name)
    result = ExportResult(out)
    try:
        with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            bag = _Bag(writer, result)
            for rec in stream_messages(source):
                _convert(bag, rec.topic, rec.log_time_ns, rec.message, range_max)
        if not result.written:
            raise InputError(f"{source}: nothing to export (no Phalanx messages in it); give a Phalanx recording")
        if single:
            (bag_dir / f"{bag_dir.name}.mcap").replace(out)
        else:
            bag_dir.replace(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result
