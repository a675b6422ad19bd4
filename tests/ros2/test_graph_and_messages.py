"""rmw_zenoh's key expressions, tokens and attachments, and the CDR conversions, checked against
values written out by hand from the protocol and against independent encoders (Zenoh's own
serializer for the attachment, a CDR layout decoded here with struct)."""

from __future__ import annotations

import math
import struct

import numpy as np
import xxhash
import zenoh.ext

from phalanx.ros2 import graph
from phalanx.ros2 import messages as m


def test_type_names_and_hashes_are_ros2_jazzys():
    assert m.dds_type(m.LASER_SCAN) == "sensor_msgs::msg::dds_::LaserScan_"
    # std_msgs/msg/String's hash as every Jazzy talker announces it
    assert (
        m.type_hash("std_msgs/msg/String") == "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )


def test_topic_keys_in_both_formats():
    h = m.type_hash(m.TWIST)
    assert (
        graph.topic_key(3, "/robot2/cmd_vel", m.dds_type(m.TWIST), h)
        == f"3/robot2/cmd_vel/geometry_msgs::msg::dds_::Twist_/{h}"
    )
    assert graph.topic_key(3, "/robot2/cmd_vel", m.dds_type(m.TWIST), h, "bridge") == "robot2/cmd_vel"


def test_liveliness_tokens_as_rmw_zenoh_writes_them():
    node = graph.NodeName(0, "aabbcc", 0, "", "phalanx_agent_1")
    assert node.token() == "@ros2_lv/0/aabbcc/0/0/NN/%/%/phalanx_agent_1"
    token = node.endpoint_token(
        11,
        graph.PUBLISHER,
        "/chatter",
        "std_msgs::msg::dds_::String_",
        m.type_hash("std_msgs/msg/String"),
        graph.qos_chunk(depth=7),
    )
    assert token == (
        "@ros2_lv/0/aabbcc/0/11/MP/%/%/phalanx_agent_1/%chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
    )
    lab = graph.NodeName(5, "ff", 2, "/lab", "n")
    assert lab.token() == "@ros2_lv/5/ff/2/2/NN/%/%lab/n"
    assert graph.qos_chunk("best_effort", "transient_local", 5) == "2:1:,5:,:,:,,"


def test_the_gid_is_xxh3_128_of_the_token_low_half_first():
    token = "@ros2_lv/0/aabbcc/0/11/MP/%/%/talker/%chatter/x/y/::,7:,:,:,,"
    digest = xxhash.xxh3_128(token.encode()).digest()  # big-endian: high 64 bits first
    assert graph.gid(token) == digest[8:][::-1] + digest[:8][::-1]


def test_the_attachment_is_zenohs_own_serialization_of_seq_stamp_gid():
    gid = bytes(range(16))
    att = graph.Attachment(7, 1_700_000_000_123_456_789, gid)
    raw = att.encode()
    assert len(raw) == graph.ATTACHMENT_BYTES
    # zenoh-ext's serializer (what zenoh-cpp's rmw_zenoh uses): int64, int64, the 16 bytes as a sequence
    ext = zenoh.ext
    expected = ext.z_serialize((ext.Int64(7), ext.Int64(1_700_000_000_123_456_789), [ext.UInt8(b) for b in gid]))
    assert raw == expected.to_bytes()
    assert raw[:16] == struct.pack("<qq", 7, 1_700_000_000_123_456_789) and raw[16] == 16 and raw[17:] == gid
    assert graph.parse_attachment(raw) == att
    assert graph.parse_attachment(raw[:-1]) is None and graph.parse_attachment(None) is None


def test_a_twist_is_the_cdr_layout_of_two_vector3s():
    raw = m.encode(m.twist(0.25, -0.5))
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    assert struct.unpack("<6d", raw[4:]) == (0.25, -0.5, 0.0, 0.0, 0.0, 0.0)
    assert m.velocity_from_twist(m.decode(raw, m.TWIST)) == (0.25, -0.5, 0.0)
    st = m.decode(m.encode(m.twist_stamped(0.1, 0.2, 12.5, "robot1/base_link")), m.TWIST_STAMPED)
    assert m.velocity_from_twist(st) == (0.1, 0.2, 0.0)
    assert (st.header.stamp.sec, st.header.stamp.nanosec, st.header.frame_id) == (12, 500_000_000, "robot1/base_link")


def test_a_laser_scan_becomes_a_sweep_with_the_messages_angles():
    ranges = np.array([1.0, 0.0, 2.0, 50.0, np.nan, 0.05], dtype=np.float32)
    msg = m.decode(m.encode(m.laser_scan(3.0, "laser", -math.pi, 0.1, 0.2, ranges, 0.1, 12.0)), m.LASER_SCAN)
    assert math.isinf(msg.ranges[1])  # Phalanx's "no return" goes out as +inf (REP 117)
    sweep = m.sweep_from_laser_scan(msg, 2, 9)
    assert (sweep.robot, sweep.seq) == (2, 9)
    # LaserScan's angles and times are float32
    np.testing.assert_allclose(
        [sweep.angle_min, sweep.angle_increment, sweep.sweep_period], [-math.pi, 0.1, 0.2], rtol=1e-6
    )
    assert sweep.ranges.tolist() == [1.0, 0.0, 2.0, 0.0, 0.0, 0.0]  # out of [0.1, 12] or NaN: no return


def test_a_clockwise_scan_is_turned_counter_clockwise():
    ranges = np.array([1.0, 2.0, 3.0], dtype=np.float32)
    msg = m.laser_scan(0.0, "laser", 0.5, -0.25, 0.1, ranges, 0.0, 10.0)
    sweep = m.sweep_from_laser_scan(msg, 1, 0)
    assert sweep.angle_min == 0.0 and sweep.angle_increment == 0.25
    assert sweep.ranges.tolist() == [3.0, 2.0, 1.0]  # beam at 0.0 rad saw 3 m, as before


def test_an_impossible_scan_is_refused_with_a_reason():
    msg = m.laser_scan(0.0, "laser", 0.0, 0.0, 0.1, np.ones(3, dtype=np.float32), 0.0, 10.0)
    assert m.sweep_from_laser_scan(msg, 1, 0) == "schema"


def test_odometry_twist_is_in_the_body_frame():
    odom = m.decode(
        m.encode(m.odometry(1.0, "world", "robot1/base_link", 2.0, 3.0, math.pi / 2, (0.0, 0.3))), m.ODOMETRY
    )
    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (2.0, 3.0)
    assert math.isclose(2 * math.atan2(odom.pose.pose.orientation.z, odom.pose.pose.orientation.w), math.pi / 2)
    assert math.isclose(odom.twist.twist.linear.x, 0.3) and abs(odom.twist.twist.linear.y) < 1e-12
