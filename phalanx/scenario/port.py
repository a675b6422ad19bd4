"""``[port]``: where every agent's scans come from and its velocity goes (docs/ROBOTS.md).

The Phalanx world server (``world``), a ROS 2 robot over rmw_zenoh (``ros2``), or an RPLIDAR and
a motor controller on serial lines (``serial``). Each robot's config holds the port with its
ROS 2 names resolved for it (:func:`port_for_robot`).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from phalanx.scenario.base import Spec

ROS_NAME = r"^(/?[A-Za-z{][A-Za-z0-9_{}]*)(/[A-Za-z{][A-Za-z0-9_{}]*)*$"
"""A ROS 2 topic or namespace name (``{robot}`` stands for the robot's id)."""


class Ros2PortSpec(Spec, frozen=True):
    """The ROS 2 port (``[port] kind = "ros2"``): LaserScan in, Twist out, over rmw_zenoh.

    Topic names may hold ``{robot}``, replaced by the robot's id; a relative name is put under
    ``namespace``. docs/ROBOTS.md has the key expressions and QoS this speaks.
    """

    domain_id: Annotated[
        int, Meta(ge=0, le=232, description="ROS_DOMAIN_ID of the robots' ROS 2 graph (the first key chunk)")
    ] = 0
    namespace: Annotated[
        str,
        Meta(
            pattern=r"^(/[A-Za-z{][A-Za-z0-9_{}]*)*$",
            description="ROS namespace put in front of relative topic names, e.g. `/lab`; empty for none",
        ),
    ] = ""
    scan_topic: Annotated[
        str, Meta(pattern=ROS_NAME, description="the sensor_msgs/msg/LaserScan topic the agent subscribes")
    ] = "/robot{robot}/scan"
    cmd_vel_topic: Annotated[str, Meta(pattern=ROS_NAME, description="the velocity topic the agent publishes")] = (
        "/robot{robot}/cmd_vel"
    )
    odom_topic: Annotated[
        str, Meta(pattern=ROS_NAME, description="the nav_msgs/msg/Odometry topic the world's ROS 2 stand-in publishes")
    ] = "/robot{robot}/odom"
    twist_stamped: Annotated[
        bool, Meta(description="publish geometry_msgs/msg/TwistStamped instead of geometry_msgs/msg/Twist")
    ] = False
    base_frame: Annotated[
        str,
        Meta(
            min_length=1,
            description=(
                "the robot's body frame: frame_id of TwistStamped commands, of the stand-in's scans, odometry child and tf"
            ),
        ),
    ] = "robot{robot}/base_link"
    scan_frames: Annotated[
        list[str],
        Meta(
            description=(
                "frame_ids a scan may carry (frames aligned with the base); a scan in another frame is dropped and "
                "counted; empty accepts any"
            )
        ),
    ] = []
    key_format: Annotated[
        Literal["rmw_zenoh", "bridge"],
        Meta(
            description=(
                "`rmw_zenoh`: ROS 2's Zenoh middleware (`<domain>/<topic>/<type>/<hash>`, attachments, liveliness); "
                "`bridge`: zenoh-bridge-ros2dds (`<topic>` alone, plain CDR)"
            )
        ),
    ] = "rmw_zenoh"
    reliability: Annotated[
        Literal["reliable", "best_effort"], Meta(description="QoS reliability the agent's endpoints declare")
    ] = "reliable"
    durability: Annotated[
        Literal["volatile", "transient_local"], Meta(description="QoS durability the agent's endpoints declare")
    ] = "volatile"
    depth: Annotated[int, Meta(ge=1, le=1000, description="QoS history depth (keep last) the endpoints declare")] = 10
    scan_timeout_s: Annotated[
        float, Meta(gt=0, description="no scan for this long: the lidar link is lost and the robot is stopped")
    ] = 1.0


class SerialPortSpec(Spec, frozen=True):
    """The serial port (``[port] kind = "serial"``): an RPLIDAR A1/A2 and a motor controller
    speaking Phalanx's motor line protocol (docs/ROBOTS.md)."""

    lidar_device: Annotated[str, Meta(min_length=1, description="the RPLIDAR's serial device")] = "/dev/ttyUSB0"
    lidar_baud: Annotated[
        int, Meta(gt=0, description="the RPLIDAR's baud rate", extra={"hint": "A1 and A2: 115200; A2M8-R4+: 256000"})
    ] = 115200
    lidar_yaw_deg: Annotated[
        float, Meta(description="the LIDAR's 0 degree mark, counter-clockwise from the robot's forward axis")
    ] = 0.0
    beams: Annotated[int, Meta(ge=8, le=8192, description="beams the revolution is binned into (360: 1 degree)")] = 360
    motor_device: Annotated[str, Meta(min_length=1, description="the motor controller's serial device")] = (
        "/dev/ttyACM0"
    )
    motor_baud: Annotated[int, Meta(gt=0, description="the motor controller's baud rate")] = 115200
    motor_watchdog_ms: Annotated[
        int,
        Meta(
            ge=50,
            le=5000,
            description="the controller stops the wheels when no set-point came for this long",
            extra={"unit": "ms"},
        ),
    ] = 500
    scan_timeout_s: Annotated[
        float, Meta(gt=0, description="no revolution for this long: the lidar link is lost and the robot is stopped")
    ] = 1.0


class PortSpec(Spec, frozen=True):
    """Where every agent's scans come from and its velocity goes (docs/ROBOTS.md)."""

    kind: Annotated[
        Literal["world", "ros2", "serial"],
        Meta(
            description=(
                "`world`: the Phalanx world server; `ros2`: a ROS 2 robot over rmw_zenoh; `serial`: an RPLIDAR and a "
                "motor controller on serial lines"
            )
        ),
    ] = "world"
    ros2: Ros2PortSpec = Ros2PortSpec()
    serial: SerialPortSpec = SerialPortSpec()


def ros_topic(namespace: str, topic: str, robot: int) -> str:
    """The fully qualified ROS 2 name of ``topic`` for robot ``robot`` (id): ``{robot}`` replaced,
    a relative name put under ``namespace``. ``ros_topic("/lab", "robot{robot}/scan", 2)`` is
    ``/lab/robot2/scan``."""
    name = topic.replace("{robot}", str(robot))
    if name.startswith("/"):
        return name
    return f"{namespace.replace('{robot}', str(robot))}/{name}"


def port_for_robot(port: PortSpec, robot: int) -> PortSpec:
    """``port`` as robot ``robot`` (id) uses it: its ROS 2 topics fully qualified and its own."""
    ros2 = port.ros2
    resolved = msgspec.structs.replace(
        ros2,
        namespace=ros2.namespace.replace("{robot}", str(robot)),
        scan_topic=ros_topic(ros2.namespace, ros2.scan_topic, robot),
        cmd_vel_topic=ros_topic(ros2.namespace, ros2.cmd_vel_topic, robot),
        odom_topic=ros_topic(ros2.namespace, ros2.odom_topic, robot),
        base_frame=ros2.base_frame.replace("{robot}", str(robot)),
    )
    return msgspec.structs.replace(port, ros2=resolved)
