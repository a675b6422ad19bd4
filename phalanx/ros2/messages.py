"""ROS 2 messages as CDR bytes, through ``rosbags``' type store (ROS 2 Jazzy's definitions).

Phalanx writes no CDR of its own: every message is built as the type store's dataclass and
serialized with :meth:`rosbags.typesys.store.Typestore.serialize_cdr` (little-endian CDR with its
4-byte encapsulation header, as rmw_zenoh and rosbag2 carry it). The conversions to and from
Phalanx's own values are here, at the edge:

- :func:`sweep_from_laser_scan`: ``sensor_msgs/msg/LaserScan`` -> :class:`LidarSweep`, the angles
  and the sweep time from the message, a range outside ``[range_min, range_max]`` (or not finite)
  as no return (0), a clockwise scan (negative increment) turned counter-clockwise;
- :func:`twist` / :func:`twist_stamped` and :func:`velocity_from_twist`: a body-frame velocity;
- :func:`laser_scan`, :func:`odometry`, :func:`transforms`: what the world's ROS 2 stand-in and
  ``phalanx export --ros2`` send and write.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from phalanx.agents.inputs import LidarSweep

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

LASER_SCAN = "sensor_msgs/msg/LaserScan"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POLYGON_STAMPED = "geometry_msgs/msg/PolygonStamped"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"

_T = TYPESTORE.types


def dds_type(typename: str) -> str:
    """The DDS name of a ROS 2 type, as rmw_zenoh puts it in keys: ``sensor_msgs/msg/LaserScan``
    -> ``sensor_msgs::msg::dds_::LaserScan_``."""
    package, kind, name = typename.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def type_hash(typename: str) -> str:
    """The type's ``RIHS01_<sha256>`` hash (REP 2011), computed by rosbags from its definition."""
    return str(TYPESTORE.hash_rihs01(typename))


def msgdef(typename: str) -> str:
    """The type's ``ros2msg`` definition with its dependencies (what a rosbag2 MCAP schema holds)."""
    return str(TYPESTORE.generate_msgdef(typename, ros_version=2)[0])


def encode(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, typename: str) -> Any:
    """The message in ``data``; raises (any exception) on bytes that are not one."""
    return TYPESTORE.deserialize_cdr(bytes(data), typename)


def stamp(t_s: float) -> Any:
    """``builtin_interfaces/msg/Time`` of ``t_s`` [s]."""
    sec = math.floor(t_s)
    return _T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


def stamp_seconds(t: Any) -> float:
    return float(t.sec) + float(t.nanosec) * 1e-9


def header(t_s: float, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=stamp(t_s), frame_id=frame_id)


def _vector3(x: float, y: float, z: float) -> Any:
    return _T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _quaternion_yaw(yaw: float) -> Any:
    return _T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def twist(vx: float, vy: float, wz: float = 0.0) -> Any:
    """``geometry_msgs/msg/Twist``: (vx, vy) [m/s; body frame], ``wz`` [rad/s]."""
    return _T[TWIST](linear=_vector3(vx, vy, 0.0), angular=_vector3(0.0, 0.0, wz))


def twist_stamped(vx: float, vy: float, t_s: float, frame_id: str, wz: float = 0.0) -> Any:
    return _T[TWIST_STAMPED](header=header(t_s, frame_id), twist=twist(vx, vy, wz))


def velocity_from_twist(msg: Any) -> tuple[float, float, float]:
    """(vx, vy, wz) [m/s, m/s, rad/s; body frame] of a Twist or a TwistStamped."""
    t = msg.twist if msg.__msgtype__ == TWIST_STAMPED else msg
    return float(t.linear.x), float(t.linear.y), float(t.angular.z)


def laser_scan(
    t_s: float,
    frame_id: str,
    angle_min: float,
    angle_increment: float,
    scan_time: float,
    ranges: np.ndarray,
    range_min: float,
    range_max: float,
) -> Any:
    """``sensor_msgs/msg/LaserScan``; a 0 range (Phalanx's no return) goes out as +inf, as REP 117
    asks of a beam that saw nothing within ``range_max``."""
    r = np.asarray(ranges, dtype=np.float32).copy()
    r[r <= 0.0] = np.inf
    n = len(r)
    return _T[LASER_SCAN](
        header=header(t_s, frame_id),
        angle_min=float(angle_min),
        angle_max=float(angle_min + (n - 1) * angle_increment),
        angle_increment=float(angle_increment),
        time_increment=float(scan_time / n) if n else 0.0,
        scan_time=float(scan_time),
        range_min=float(range_min),
        range_max=float(range_max),
        ranges=r,
        intensities=np.zeros(0, dtype=np.float32),
    )


def sweep_from_laser_scan(msg: Any, robot: int, seq: int) -> LidarSweep | str:
    """The agent's view of a LaserScan, or why it cannot be one (``schema``, ``non_finite``)."""
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    n = len(ranges)
    a0, inc = float(msg.angle_min), float(msg.angle_increment)
    if n == 0 or not (math.isfinite(a0) and math.isfinite(inc)) or inc == 0.0:
        return "schema"
    period = float(msg.scan_time) if msg.scan_time > 0 else float(msg.time_increment) * n
    if not math.isfinite(period) or period < 0:
        return "non_finite"
    lo, hi = float(msg.range_min), float(msg.range_max)
    valid = np.isfinite(ranges) & (ranges >= lo) & (ranges <= hi)
    out = np.where(valid, ranges, np.float32(0.0)).astype(np.float32)
    if inc < 0:  # a clockwise scan: the same beams, counter-clockwise
        out = out[::-1].copy()
        a0, inc = a0 + (n - 1) * inc, -inc
    return LidarSweep(robot, seq, a0, inc, period, out)


def odometry(
    t_s: float, frame_id: str, child_frame_id: str, x: float, y: float, yaw: float, v_world: tuple[float, float]
) -> Any:
    """``nav_msgs/msg/Odometry``: the pose in ``frame_id``, the twist in the child (body) frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), orientation=_quaternion_yaw(yaw)
    )
    return _T[ODOMETRY](
        header=header(t_s, frame_id),
        child_frame_id=child_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist(vx, vy), covariance=np.zeros(36)),
    )


def transforms(t_s: float, parent: str, poses: list[tuple[str, float, float, float]]) -> Any:
    """``tf2_msgs/msg/TFMessage``: ``parent`` -> each ``(child, x, y, yaw)``."""
    out = []
    for child, x, y, yaw in poses:
        tr = _T["geometry_msgs/msg/Transform"](translation=_vector3(x, y, 0.0), rotation=_quaternion_yaw(yaw))
        out.append(
            _T["geometry_msgs/msg/TransformStamped"](header=header(t_s, parent), child_frame_id=child, transform=tr)
        )
    return _T[TF_MESSAGE](transforms=out)


def pose_array(t_s: float, frame_id: str, poses: list[tuple[float, float, float]]) -> Any:
    """``geometry_msgs/msg/PoseArray`` of planar poses ``(x, y, yaw)`` [m, m, rad]."""
    out = [
        _T["geometry_msgs/msg/Pose"](
            position=_T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), orientation=_quaternion_yaw(h)
        )
        for x, y, h in poses
    ]
    return _T[POSE_ARRAY](header=header(t_s, frame_id), poses=out)


def polygon(t_s: float, frame_id: str, points: np.ndarray) -> Any:
    """``geometry_msgs/msg/PolygonStamped`` through ``points`` (k, 2) [m]."""
    pts = [_T["geometry_msgs/msg/Point32"](x=float(x), y=float(y), z=0.0) for x, y in points]
    return _T[POLYGON_STAMPED](header=header(t_s, frame_id), polygon=_T["geometry_msgs/msg/Polygon"](points=pts))


def float64_array(values: np.ndarray, label: str, ids: list[int]) -> Any:
    """``std_msgs/msg/Float64MultiArray`` of ``values`` (k,), one dimension named ``label``
    with the ``ids`` (e.g. neighbour ids) in its label: ``neighbors 2,4``."""
    v = np.asarray(values, dtype=np.float64)
    dim = _T["std_msgs/msg/MultiArrayDimension"](
        label=f"{label} {','.join(str(i) for i in ids)}", size=len(v), stride=len(v)
    )
    layout = _T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    return _T[FLOAT64_ARRAY](layout=layout, data=v)
