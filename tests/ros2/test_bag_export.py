"""``phalanx export RUN.mcap --ros2 OUT.mcap``: a simulated run of the paper's square written as
a rosbag2 MCAP, read back with rosbags (its AnyReader, its own CDR deserializer, the schemas in
the file) and converted by rosbags to a ROS 1 bag; the values are the recording's."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.convert import convert
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as Ros1Reader
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.recording import read_recording
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep
from tests.runtime.helpers import REPO

SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "run.mcap"
    run_lockstep(load_scenario(SCENARIO), 6.0, out, include_scans=True)
    return out


def _read(path):
    with AnyReader([path]) as reader:
        by_topic: dict[str, list] = {}
        types = {c.topic: c.msgtype for c in reader.connections}
        schemas = {c.topic: c.msgdef.data for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return types, schemas, by_topic


def test_the_bag_holds_every_robot_as_ros2_would_with_the_recordings_values(recording, tmp_path):
    out = tmp_path / "run.ros2.mcap"
    res = CliRunner().invoke(app, ["export", str(recording), "--ros2", str(out)])
    assert res.exit_code == 0, res.output
    assert "exported" in res.output and str(out) in res.output
    types, schemas, got = _read(out)
    for k in (1, 2, 3, 4):
        assert types[f"/robot{k}/scan"] == "sensor_msgs/msg/LaserScan"
        assert types[f"/robot{k}/cmd_vel"] == "geometry_msgs/msg/Twist"
        assert types[f"/robot{k}/odom"] == "nav_msgs/msg/Odometry"
        assert types[f"/robot{k}/muhat"] == "std_msgs/msg/Float64MultiArray"
    assert types["/tf"] == "tf2_msgs/msg/TFMessage"
    assert types["/formation/poses"] == "geometry_msgs/msg/PoseArray"
    assert types["/formation/desired"] == "geometry_msgs/msg/PolygonStamped"
    assert "float32[] ranges" in schemas["/robot1/scan"] and "MSG: std_msgs/Header" in schemas["/robot1/scan"]

    rec = read_recording(recording)
    # commands: the same count and values, robot by robot
    for k in (1, 2, 3, 4):
        twists = [msg for _, msg in got[f"/robot{k}/cmd_vel"]]
        cmds = rec.commands[k]
        assert len(twists) == len(cmds.vx)
        np.testing.assert_allclose([t.linear.x for t in twists], cmds.vx)
        np.testing.assert_allclose([t.linear.y for t in twists], cmds.vy)
    # odometry: the truth's positions and headings, in the world frame
    odoms = got["/robot2/odom"]
    assert len(odoms) == len(rec.truth.t)
    _, last = odoms[-1]
    assert (last.header.frame_id, last.child_frame_id) == ("world", "robot2/base_link")
    np.testing.assert_allclose(
        [last.pose.pose.position.x, last.pose.pose.position.y], rec.truth.positions[-1, 1], atol=1e-6
    )
    yaw = 2 * math.atan2(last.pose.pose.orientation.z, last.pose.pose.orientation.w)
    assert math.isclose(math.remainder(yaw - rec.truth.headings[-1, 1], 2 * math.pi), 0.0, abs_tol=1e-6)
    (tf_t, tf), (pa_t, poses) = got["/tf"][-1], got["/formation/poses"][-1]
    assert [t.child_frame_id for t in tf.transforms] == [f"robot{k}/base_link" for k in (1, 2, 3, 4)]
    assert len(poses.poses) == 4 and tf_t == pa_t
    # scans: the robot's beams, no return as +inf beyond range_max
    _, scan = got["/robot1/scan"][-1]
    assert scan.header.frame_id == "robot1/base_link" and len(scan.ranges) == 360
    assert np.isfinite(scan.ranges).any() and np.isinf(scan.ranges).any()
    assert scan.range_max == pytest.approx(load_scenario(SCENARIO).world.lidar.max_range_m)


def test_rosbags_converts_the_export_to_a_ros1_bag(recording, tmp_path):
    out = tmp_path / "bag"
    res = CliRunner().invoke(app, ["export", str(recording), "--ros2", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "metadata.yaml").exists() and (out / "bag.mcap").exists()  # a rosbag2 directory
    ros1 = tmp_path / "run.bag"
    convert([out], ros1, "", 1, None, "file", None, None, [], [], [], [])
    with Ros1Reader(ros1) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        count = reader.message_count
    assert topics["/robot1/cmd_vel"] == "geometry_msgs/msg/Twist" and topics["/tf"] == "tf2_msgs/msg/TFMessage"
    _, _, got = _read(out)
    assert count == sum(len(v) for v in got.values())


def test_exporting_refuses_to_overwrite_and_names_what_is_missing(recording, tmp_path):
    out = tmp_path / "x.mcap"
    out.write_text("")
    res = CliRunner().invoke(app, ["export", str(recording), "--ros2", str(out)])
    assert res.exit_code == 2 and "--force" in res.output
    res = CliRunner().invoke(app, ["export", str(tmp_path / "none.mcap"), "--ros2", str(tmp_path / "y.mcap")])
    assert res.exit_code == 2 and "no such recording" in res.output
