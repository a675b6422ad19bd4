"""Phalanx's ROS 2 port against an rmw_zenoh peer it did not write: zenoh-ros2-sdk (PyPI), a
pure-Python implementation of rmw_zenoh's keys, liveliness tokens, attachments and REP 2011 type
hashes, which computes those hashes itself from the .msg definitions written out below. It runs
as its own process (tests/ros2/sdk_robot.py) against a Zenoh router on loopback: the LaserScan it
publishes reaches the agent as a sweep with its return where it put it, and the Twist the agent
sends is decoded by it with the agent's values."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import zenoh

from phalanx.clock import WallClock
from phalanx.ros2 import messages as m
from phalanx.runtime.ros2_port import Ros2Port
from phalanx.scenario.port import PortSpec, Ros2PortSpec, port_for_robot
from phalanx.wire.messages import VelocityCommand
from tests.runtime.helpers import REPO, Process, free_port, wait_until

pytestmark = pytest.mark.multiprocess

# the ROS 2 Jazzy definitions (comments and constants left out: neither enters the type hash)
MESSAGES = {
    "builtin_interfaces/msg/Time.msg": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header.msg": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "sensor_msgs/msg/LaserScan.msg": (
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
        "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
        "float32[] ranges\nfloat32[] intensities\n"
    ),
    "geometry_msgs/msg/Vector3.msg": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Twist.msg": "Vector3 linear\nVector3 angular\n",
}


@pytest.fixture
def router_port():
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting", '{"multicast": {"enabled": false}, "gossip": {"enabled": false}}')
    router = zenoh.open(conf)
    yield port
    router.close()


def test_an_independent_rmw_zenoh_peer_and_the_agent_understand_each_other(tmp_path, router_port):
    messages = tmp_path / "messages"
    for rel, text in MESSAGES.items():
        (messages / rel).parent.mkdir(parents=True, exist_ok=True)
        (messages / rel).write_text(text)
    robot = Process(
        [
            sys.executable,
            str(REPO / "tests" / "ros2" / "sdk_robot.py"),
            "--router-port",
            str(router_port),
            "--messages",
            str(messages),
        ],
        tmp_path / "sdk_robot.log",
    )
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{router_port}"]')
    conf.insert_json5("scouting", '{"multicast": {"enabled": false}, "gossip": {"enabled": false}}')
    session = zenoh.open(conf)
    spec = port_for_robot(PortSpec(kind="ros2", ros2=Ros2PortSpec()), 1).ros2
    port = Ros2Port(session, spec, 1, WallClock())
    try:
        assert robot.wait_for_log('"ready": true', 30.0), robot.log_text()[-3000:]
        ready = json.loads(next(line for line in robot.log_text().splitlines() if '"ready"' in line))
        # the SDK built the same keys from its own hashes of the definitions
        assert (ready["scan_key"], ready["cmd_key"]) == (port.scan_key, port.cmd_key)
        scan = None

        def scan_arrives() -> bool:
            nonlocal scan
            scan = port.take_scan()
            return scan is not None

        assert wait_until(scan_arrives, 20.0), robot.log_text()[-3000:]
        sweep = scan.scan
        assert port.last_frame == "robot1/laser"
        (hit,) = np.flatnonzero(sweep.ranges)
        assert math.isclose(sweep.angle_min + hit * sweep.angle_increment, math.radians(30.0), abs_tol=1e-6)
        assert sweep.ranges[hit] == np.float32(1.25) and math.isclose(sweep.sweep_period, 0.1, rel_tol=1e-6)

        def twist_decoded() -> bool:
            port.send(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.125, vy=-0.0625))
            return '"vx": 0.125' in robot.log_text()

        assert wait_until(twist_decoded, 20.0, 0.1), robot.log_text()[-3000:]
        twist = json.loads(next(line for line in robot.log_text().splitlines() if '"vx"' in line))
        assert twist == {"vx": 0.125, "vy": -0.0625, "wz": 0.0}
        assert m.type_hash(m.LASER_SCAN) in ready["scan_key"]
    finally:
        port.close()
        session.close()
        robot.stop()
