"""The world's robots served as ROS 2 would serve them (``[port] kind = "ros2"``).

:class:`Ros2Robots` wraps the world server's transport; the server never knows. Robot K is the
ROS 2 node ``phalanx_robot_K`` (in the port's namespace): each scan the world publishes on
``scan/K`` also goes out as ``sensor_msgs/msg/LaserScan`` on K's ``scan_topic`` (frame
``base_frame``, stamped with wall time), each ``truth`` as ``nav_msgs/msg/Odometry`` on K's
``odom_topic`` (pose in ``world``, twist in ``base_frame``) and one ``tf2_msgs/msg/TFMessage`` on
``/tf`` (``world`` -> every robot's ``base_frame``), from the node ``phalanx_world``; a Twist (or
TwistStamped) on K's ``cmd_vel_topic`` reaches the server as K's ``VelocityCommand``. A Twist
that does not decode is dropped, counted and logged every few seconds at most.

:func:`ros2_keys` is the same layout as key expressions, for the router's ACL.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable

import zenoh

from phalanx.ros2 import graph
from phalanx.ros2 import messages as m
from phalanx.runtime.ros2_node import Ros2Node, Ros2Publisher
from phalanx.runtime.ros2_port import agent_node_name, spec_qos
from phalanx.runtime.session import Ros2Keys
from phalanx.scenario.port import Ros2PortSpec, port_for_robot
from phalanx.scenario.schema import Scenario
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Scan, Truth, VelocityCommand, unpack_f32
from phalanx.wire.transport import Handler, Transport

log = logging.getLogger("phalanx.ros2")

TF_TOPIC = "/tf"
WORLD_FRAME = "world"
WORLD_NODE = "phalanx_world"
DROP_LOG_INTERVAL_S = 5.0


def robot_node_name(robot: int) -> str:
    return f"phalanx_robot_{robot}"


def robot_specs(scenario: Scenario) -> dict[int, Ros2PortSpec]:
    """Each robot's ROS 2 settings, its names resolved."""
    return {r.id: port_for_robot(scenario.port, r.id).ros2 for r in scenario.robots}


def ros2_keys(scenario: Scenario) -> dict[int, Ros2Keys]:
    """Robot by robot, the key expressions its agent and its stand-in use (for the ACL); empty
    unless the scenario's agents are on the ROS 2 port."""
    out: dict[int, Ros2Keys] = {}
    if scenario.port.kind != "ros2":
        return out
    for robot, spec in robot_specs(scenario).items():
        cmd_type = m.TWIST_STAMPED if spec.twist_stamped else m.TWIST

        def key(topic: str, typename: str, spec: Ros2PortSpec = spec) -> str:
            return graph.topic_key(spec.domain_id, topic, m.dds_type(typename), m.type_hash(typename), spec.key_format)

        out[robot] = Ros2Keys(
            scan=key(spec.scan_topic, m.LASER_SCAN),
            cmd_vel=key(spec.cmd_vel_topic, cmd_type),
            odom=key(spec.odom_topic, m.ODOMETRY),
            tf=key(TF_TOPIC, m.TF_MESSAGE),
            agent_tokens=graph.node_tokens(spec.domain_id, spec.namespace, agent_node_name(robot)),
            robot_tokens=graph.node_tokens(spec.domain_id, spec.namespace, robot_node_name(robot)),
            world_tokens=graph.node_tokens(spec.domain_id, spec.namespace, WORLD_NODE),
        )
    return out


class _Robot:
    def __init__(self, node: Ros2Node, spec: Ros2PortSpec):
        qos = spec_qos(spec)
        reliable = spec.reliability == "reliable"
        self.node = node
        self.spec = spec
        self.scan = node.publisher(spec.scan_topic, m.LASER_SCAN, qos, reliable=reliable)
        self.odom = node.publisher(spec.odom_topic, m.ODOMETRY, qos, reliable=reliable)
        self.cmd_type = m.TWIST_STAMPED if spec.twist_stamped else m.TWIST


class Ros2Robots:
    """``inner`` (the world's transport) with the fleet's robots also on ROS 2 over ``session``."""

    def __init__(
        self,
        inner: Transport,
        session: zenoh.Session,
        scenario: Scenario,
        *,
        wall_time: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ):
        self.inner = inner
        self.fleet = scenario.fleet
        self.max_range_m = scenario.world.lidar.max_range_m
        self.dropped = 0
        self._wall_time = wall_time
        self._monotonic = monotonic
        self._last_drop_log = -float("inf")
        self._lock = threading.Lock()
        self._scan_decoder = decoder_for_kind("scan", self.fleet)
        self._truth_decoder = decoder_for_kind("truth", self.fleet)
        self._cmd_seq = itertools.count()
        ids = itertools.count()  # node and entity ids, unique within the session
        wall_ns = lambda: int(wall_time() * 1e9)  # noqa: E731
        specs = robot_specs(scenario)
        first = next(iter(specs.values()))
        self.robots: dict[int, _Robot] = {}
        self.nodes: list[Ros2Node] = []
        for robot, spec in specs.items():
            node = Ros2Node(
                session,
                spec.domain_id,
                spec.namespace,
                robot_node_name(robot),
                key_format=spec.key_format,
                ids=ids,
                wall_ns=wall_ns,
            )
            self.nodes.append(node)
            self.robots[robot] = _Robot(node, spec)
        world = Ros2Node(
            session, first.domain_id, first.namespace, WORLD_NODE, key_format=first.key_format, ids=ids, wall_ns=wall_ns
        )
        self.nodes.append(world)
        self._tf: Ros2Publisher = world.publisher(
            TF_TOPIC, m.TF_MESSAGE, spec_qos(first), reliable=first.reliability == "reliable"
        )

    # ------------------------------------------------------------ Transport

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)
        _, kind, robot = keys.parse(key)
        if kind == "scan" and robot in self.robots:
            msg = self._scan_decoder.decode(key, payload)
            if isinstance(msg, Scan):
                self._scan(msg)
        elif kind == "truth":
            truth = self._truth_decoder.decode(key, payload)
            if isinstance(truth, Truth):
                self._truth(truth)

    def subscribe(self, key_expr: str, handler: Handler) -> None:
        self.inner.subscribe(key_expr, handler)
        if key_expr != keys.cmd(self.fleet, "*"):
            return
        for robot, r in self.robots.items():
            r.node.subscription(
                r.spec.cmd_vel_topic, r.cmd_type, spec_qos(r.spec), self._on_twist(robot, r.cmd_type, handler)
            )

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.close()

    # ------------------------------------------------------------ conversions

    def _scan(self, msg: Scan) -> None:
        r = self.robots[msg.robot]
        ranges = unpack_f32(msg.ranges)
        laser = m.laser_scan(
            self._wall_time(),
            r.spec.base_frame,
            msg.angle_min,
            msg.angle_increment,
            msg.sweep_period,
            ranges,
            0.0,
            self.max_range_m,
        )
        r.scan.put(m.encode(laser))

    def _truth(self, truth: Truth) -> None:
        t = self._wall_time()
        pos = unpack_f32(truth.positions).reshape(-1, 2)
        heading = unpack_f32(truth.headings)
        vel = unpack_f32(truth.velocities).reshape(-1, 2)
        poses = []
        for robot, r in self.robots.items():
            i = robot - 1
            if i >= len(heading):
                continue
            x, y, yaw = float(pos[i, 0]), float(pos[i, 1]), float(heading[i])
            r.odom.put(
                m.encode(m.odometry(t, WORLD_FRAME, r.spec.base_frame, x, y, yaw, (float(vel[i, 0]), float(vel[i, 1]))))
            )
            poses.append((r.spec.base_frame, x, y, yaw))
        self._tf.put(m.encode(m.transforms(t, WORLD_FRAME, poses)))

    def _on_twist(self, robot: int, typename: str, handler: Handler) -> Handler:
        cmd_key = keys.cmd(self.fleet, robot)

        def on_twist(key: str, payload: bytes) -> None:
            try:
                vx, vy, _ = m.velocity_from_twist(m.decode(payload, typename))
            except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds on bytes that are no Twist
                self._drop(robot, type(exc).__name__)
                return
            cmd = VelocityCommand(robot=robot, seq=next(self._cmd_seq), stamp=0.0, vx=vx, vy=vy)
            handler(cmd_key, encode(cmd))  # the server's validating decoder checks it as any command

        return on_twist

    def _drop(self, robot: int, detail: str) -> None:
        with self._lock:
            self.dropped += 1
            now = self._monotonic()
            if now - self._last_drop_log < DROP_LOG_INTERVAL_S:
                return
            self._last_drop_log = now
        log.warning("robot %d dropped a velocity command that is no Twist (%s) dropped=%d", robot, detail, self.dropped)
