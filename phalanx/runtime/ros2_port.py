"""The ROS 2 port of an agent (``[port] kind = "ros2"``): LaserScan in, Twist out, over rmw_zenoh.

Robot K's agent is the ROS 2 node ``phalanx_agent_K`` in the port's namespace. It subscribes
``sensor_msgs/msg/LaserScan`` on ``scan_topic`` and publishes ``geometry_msgs/msg/Twist`` (or
``TwistStamped``) on ``cmd_vel_topic``, with the keys, liveliness tokens and attachments of
:mod:`phalanx.ros2.graph`. A scan's angles and sweep time come from the message; a scan in a
frame not listed in ``scan_frames`` (when given), or that does not decode, is dropped, counted
and logged at most every few seconds. The lidar link is ``lost`` after ``scan_timeout_s``
without a scan, and the agent then commands zero. On close the port sends a zero Twist.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import zenoh

from phalanx.agents.inputs import LINK_LOST, LINK_OK, LINK_WAITING
from phalanx.agents.ports import PortScan
from phalanx.clock import Clock
from phalanx.ros2 import graph
from phalanx.ros2 import messages as m
from phalanx.runtime.ros2_node import Ros2Node
from phalanx.scenario.port import Ros2PortSpec
from phalanx.wire.messages import VelocityCommand
from phalanx.wire.transport import NewestSample

log = logging.getLogger("phalanx.ros2")

DROP_LOG_INTERVAL_S = 5.0


def agent_node_name(robot: int) -> str:
    return f"phalanx_agent_{robot}"


def spec_qos(spec: Ros2PortSpec) -> str:
    return graph.qos_chunk(spec.reliability, spec.durability, spec.depth)


class Ros2Port:
    """Robot ``robot``'s port on ``session`` as ``spec`` says (topics already resolved for it)."""

    kind = "ros2"

    def __init__(
        self,
        session: zenoh.Session,
        spec: Ros2PortSpec,
        robot: int,
        clock: Clock,
        *,
        wall_time: Callable[[], float] = time.time,
    ):
        self.spec = spec
        self.robot = robot
        self.clock = clock
        self.dropped = 0
        self.drop_reasons: dict[str, int] = {}
        self.last_frame: str | None = None
        self._wall_time = wall_time
        self._seq = 0
        self._closed = False
        self._last_scan: float | None = None
        self._last_drop_log = -float("inf")
        self._source = spec.scan_topic
        self.node = Ros2Node(
            session,
            spec.domain_id,
            spec.namespace,
            agent_node_name(robot),
            key_format=spec.key_format,
            wall_ns=lambda: int(wall_time() * 1e9),
        )
        qos = spec_qos(spec)
        self._scans = NewestSample(clock.now)
        self.scan_key = self.node.subscription(spec.scan_topic, m.LASER_SCAN, qos, self._scans.put)
        self._cmd_type = m.TWIST_STAMPED if spec.twist_stamped else m.TWIST
        self._cmd = self.node.publisher(
            spec.cmd_vel_topic, self._cmd_type, qos, reliable=spec.reliability == "reliable"
        )
        self.cmd_key = self.node.key(spec.cmd_vel_topic, self._cmd_type)

    def _drop(self, reason: str, detail: str) -> None:
        self.dropped += 1
        self.drop_reasons[reason] = self.drop_reasons.get(reason, 0) + 1
        now = self.clock.now()
        if now - self._last_drop_log >= DROP_LOG_INTERVAL_S:
            self._last_drop_log = now
            log.warning(
                "robot %d dropped a scan on %s reason=%s (%s) dropped=%d",
                self.robot,
                self.spec.scan_topic,
                reason,
                detail,
                self.dropped,
            )

    def take_scan(self) -> PortScan | None:
        sample = self._scans.take()
        if sample is None:
            return None
        _, payload, arrived = sample
        try:
            msg = m.decode(payload, m.LASER_SCAN)
        except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds on bytes that are no LaserScan
            self._drop("undecodable", type(exc).__name__)
            return None
        frame = str(msg.header.frame_id)
        if self.spec.scan_frames and frame not in self.spec.scan_frames:
            self._drop("frame", f"frame_id {frame!r} is not one of {self.spec.scan_frames}")
            return None
        sweep = m.sweep_from_laser_scan(msg, self.robot, self._seq)
        if isinstance(sweep, str):
            self._drop(sweep, "angles or times")
            return None
        self._seq += 1
        self.last_frame = frame
        self._last_scan = arrived
        return PortScan(sweep, arrived, self._source)

    def send(self, cmd: VelocityCommand) -> None:
        self._send(cmd.vx, cmd.vy)

    def _send(self, vx: float, vy: float) -> None:
        if self.spec.twist_stamped:
            msg = m.twist_stamped(vx, vy, self._wall_time(), self.spec.base_frame)
        else:
            msg = m.twist(vx, vy)
        self._cmd.put(m.encode(msg))

    def links(self) -> dict[str, str]:
        if self._last_scan is None:
            return {"lidar": LINK_WAITING}
        fresh = self.clock.now() - self._last_scan <= self.spec.scan_timeout_s
        return {"lidar": LINK_OK if fresh else LINK_LOST}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._send(0.0, 0.0)
        except zenoh.ZError:
            pass
        self.node.close()
