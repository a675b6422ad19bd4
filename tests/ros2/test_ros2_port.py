"""The agent's ROS 2 port on real Zenoh sessions (a router and two clients in this process, on
loopback): a LaserScan put on rmw_zenoh's documented key reaches the agent as a sweep with the
message's angles, the Twist it sends is decoded with the right values and attachment, its node
and endpoints are visible as liveliness tokens, bad scans are dropped and counted, and the
zenoh-bridge-ros2dds format uses bare topic keys; the world's ROS 2 stand-in serves LaserScan,
Odometry and tf, and turns a Twist into the robot's command."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zenoh

from phalanx.agents.inputs import LINK_LOST, LINK_OK, LINK_WAITING
from phalanx.clock import WallClock
from phalanx.ros2 import graph
from phalanx.ros2 import messages as m
from phalanx.runtime.ros2_port import Ros2Port
from phalanx.runtime.ros2_robots import Ros2Robots, ros2_keys
from phalanx.scenario.load import load_scenario
from phalanx.scenario.port import PortSpec, Ros2PortSpec, port_for_robot
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import Scan, Truth, VelocityCommand, pack_f32
from tests.runtime.helpers import CONDITION_BOUND_S, free_port, wait_until

pytestmark = pytest.mark.multiprocess  # real Zenoh sessions (a router and clients in this process)

NO_SCOUTING = '{"multicast": {"enabled": false}, "gossip": {"enabled": false}}'


def _session(mode: str, endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{mode}"')
    conf.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting", NO_SCOUTING)
    return zenoh.open(conf)


@pytest.fixture
def sessions():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _session("router", endpoint)
    agent, robot = _session("client", endpoint), _session("client", endpoint)
    yield agent, robot
    for s in (robot, agent, router):
        s.close()


def _spec(**fields) -> Ros2PortSpec:
    return port_for_robot(PortSpec(kind="ros2", ros2=Ros2PortSpec(**fields)), 1).ros2


def _scan_bytes(frame: str = "robot1/laser", inc: float = 2 * math.pi / 360) -> bytes:
    ranges = np.full(360, 0.0, dtype=np.float32)
    ranges[10] = 1.25
    return m.encode(m.laser_scan(100.0, frame, -math.pi, inc, 0.1, ranges, 0.05, 12.0))


def test_a_scan_arrives_and_the_twist_goes_out_as_rmw_zenoh_lays_them_out(sessions):
    agent, robot = sessions
    clock = WallClock()
    port = Ros2Port(agent, _spec(domain_id=7, scan_timeout_s=0.5), 1, clock, wall_time=lambda: 1234.5)
    scan_key = f"7/robot1/scan/sensor_msgs::msg::dds_::LaserScan_/{m.type_hash(m.LASER_SCAN)}"
    cmd_key = f"7/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{m.type_hash(m.TWIST)}"
    assert (port.scan_key, port.cmd_key) == (scan_key, cmd_key)
    got: list[zenoh.Sample] = []
    sub = robot.declare_subscriber(cmd_key, got.append)
    try:
        assert port.links() == {"lidar": LINK_WAITING}
        scan = None

        def scan_arrives():
            nonlocal scan
            robot.put(scan_key, _scan_bytes())
            scan = port.take_scan()
            return scan is not None

        assert wait_until(scan_arrives, CONDITION_BOUND_S)
        sweep = scan.scan
        assert scan.source == "/robot1/scan" and port.last_frame == "robot1/laser"
        np.testing.assert_allclose(
            [sweep.angle_min, sweep.angle_increment, sweep.sweep_period], [-math.pi, 2 * math.pi / 360, 0.1], rtol=1e-6
        )
        assert sweep.ranges[10] == np.float32(1.25) and sweep.ranges.sum() == np.float32(1.25)
        assert port.links() == {"lidar": LINK_OK}

        def twist_arrives():
            port.send(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.12, vy=-0.03))
            return len(got) >= 2

        assert wait_until(twist_arrives, CONDITION_BOUND_S)
        first, second = got[0], got[1]
        assert m.velocity_from_twist(m.decode(first.payload.to_bytes(), m.TWIST)) == (0.12, -0.03, 0.0)
        a1 = graph.parse_attachment(first.attachment.to_bytes())
        a2 = graph.parse_attachment(second.attachment.to_bytes())
        assert (a1.seq, a2.seq) == (1, 2) and a1.source_timestamp_ns == 1234_500_000_000
        tokens = [str(r.ok.key_expr) for r in robot.liveliness().get("@ros2_lv/7/**", timeout=5.0) if r.ok]
        zid = str(agent.zid())
        assert f"@ros2_lv/7/{zid}/0/0/NN/%/%/phalanx_agent_1" in tokens
        (pub_token,) = [t for t in tokens if "/MP/" in t]
        assert pub_token.endswith(
            f"/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/{m.type_hash(m.TWIST)}/::,10:,:,:,,"
        )
        assert a1.gid == graph.gid(pub_token)
        assert any("/MS/" in t and "%robot1%scan" in t for t in tokens)
        assert wait_until(lambda: port.links() == {"lidar": LINK_LOST}, CONDITION_BOUND_S)  # no scan for 0.5 s
        port.close()  # closing stops the robot
        assert wait_until(
            lambda: m.velocity_from_twist(m.decode(got[-1].payload.to_bytes(), m.TWIST)) == (0.0, 0.0, 0.0),
            CONDITION_BOUND_S,
        )
    finally:
        sub.undeclare()
        port.close()


def test_scans_in_another_frame_or_not_cdr_are_dropped_and_counted(sessions):
    agent, robot = sessions
    port = Ros2Port(agent, _spec(scan_frames=["robot1/laser"]), 1, WallClock())
    try:
        for payload, reason in (
            (_scan_bytes(frame="map"), "frame"),
            (b"\x00\x01\x00\x00junk", "undecodable"),
            (_scan_bytes(inc=0.0), "schema"),
        ):

            def dropped(payload=payload, reason=reason):
                robot.put(port.scan_key, payload)
                assert port.take_scan() is None  # none of them is a scan the agent may use
                return port.drop_reasons.get(reason, 0) >= 1

            assert wait_until(dropped, 20.0), port.drop_reasons
        assert port.dropped == sum(port.drop_reasons.values())
    finally:
        port.close()


def test_twist_stamped_carries_the_base_frame_and_the_wall_time(sessions):
    agent, robot = sessions
    port = Ros2Port(
        agent, _spec(twist_stamped=True, base_frame="robot1/base_link"), 1, WallClock(), wall_time=lambda: 42.25
    )
    got: list[bytes] = []
    sub = robot.declare_subscriber(port.cmd_key, lambda s: got.append(s.payload.to_bytes()))
    try:
        assert "TwistStamped_" in port.cmd_key

        def arrives():
            port.send(VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.2, vy=0.1))
            return bool(got)

        assert wait_until(arrives, CONDITION_BOUND_S)
        msg = m.decode(got[0], m.TWIST_STAMPED)
        assert m.velocity_from_twist(msg) == (0.2, 0.1, 0.0)
        assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == (
            "robot1/base_link",
            42,
            250_000_000,
        )
    finally:
        sub.undeclare()
        port.close()


def test_the_bridge_format_uses_bare_topic_keys_and_declares_no_tokens(sessions):
    agent, robot = sessions
    port = Ros2Port(agent, _spec(key_format="bridge", namespace="/lab", scan_topic="robot{robot}/scan"), 1, WallClock())
    try:
        assert (port.scan_key, port.cmd_key) == ("lab/robot1/scan", "robot1/cmd_vel")
        assert port.node.tokens == []

        def arrives():
            robot.put("lab/robot1/scan", _scan_bytes())
            return port.take_scan() is not None

        assert wait_until(arrives, CONDITION_BOUND_S)
    finally:
        port.close()


def test_the_worlds_stand_in_serves_scans_odometry_tf_and_takes_twists(sessions):
    world_session, tool = sessions
    scenario = load_scenario(None, ["port.kind=ros2"])
    fleet = scenario.fleet
    bus = InMemoryBus()
    on_bus: list[str] = []
    bus.subscribe(keys.scan(fleet, "*"), lambda k, p: on_bus.append(k))
    stand_in = Ros2Robots(bus, world_session, scenario, wall_time=lambda: 50.0)
    got: dict[str, list[bytes]] = {"scan": [], "odom": [], "tf": []}
    ros2 = ros2_keys(scenario)
    subs = [
        tool.declare_subscriber(ros2[2].scan, lambda s: got["scan"].append(s.payload.to_bytes())),
        tool.declare_subscriber(ros2[3].odom, lambda s: got["odom"].append(s.payload.to_bytes())),
        tool.declare_subscriber(ros2[1].tf, lambda s: got["tf"].append(s.payload.to_bytes())),
    ]
    commands: list[tuple[str, bytes]] = []
    stand_in.subscribe(keys.cmd(fleet, "*"), lambda k, p: commands.append((k, p)))
    ranges = np.zeros(360, dtype=np.float32)
    ranges[90] = 0.8
    scan = Scan(
        robot=2,
        seq=5,
        stamp=1.0,
        angle_min=0.0,
        angle_increment=2 * math.pi / 360,
        sweep_period=0.1,
        ranges=pack_f32(ranges),
    )
    n = scenario.n
    truth = Truth(
        stamp=1.0,
        positions=pack_f32(np.arange(2 * n, dtype=float)),
        headings=pack_f32(np.full(n, 0.5)),
        velocities=pack_f32(np.zeros(2 * n)),
    )
    try:

        def served() -> bool:
            stand_in.publish(keys.scan(fleet, 2), encode(scan))
            stand_in.publish(keys.truth(fleet), encode(truth))
            return all(got.values())

        assert wait_until(served, CONDITION_BOUND_S)
        assert on_bus and on_bus[0] == keys.scan(fleet, 2)  # the Phalanx scan still goes to the recorder
        laser = m.decode(got["scan"][0], m.LASER_SCAN)
        assert laser.header.frame_id == "robot2/base_link" and laser.ranges[90] == np.float32(0.8)
        assert math.isinf(laser.ranges[0]) and laser.range_max == np.float32(scenario.world.lidar.max_range_m)
        odom = m.decode(got["odom"][0], m.ODOMETRY)
        assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (4.0, 5.0)  # robot 3: positions[2]
        tf = m.decode(got["tf"][0], m.TF_MESSAGE)
        assert [t.child_frame_id for t in tf.transforms] == [f"robot{k}/base_link" for k in range(1, n + 1)]

        def driven() -> bool:
            tool.put(ros2[2].cmd_vel, m.encode(m.twist(0.07, -0.02)))
            return bool(commands)

        assert wait_until(driven, CONDITION_BOUND_S)
        key, payload = commands[0]
        cmd = decoder_for_kind("cmd", fleet).decode(key, payload)
        assert key == keys.cmd(fleet, 2) and (cmd.robot, cmd.vx, cmd.vy) == (2, 0.07, -0.02)

        def dropped() -> bool:
            tool.put(ros2[2].cmd_vel, b"not a twist")
            return stand_in.dropped > 0

        assert wait_until(dropped, CONDITION_BOUND_S)
    finally:
        for s in subs:
            s.undeclare()
        stand_in.close()
