"""Recordings carry Foxglove's well-known schemas; every message parses against the published schema.

A short lock-step sim with scans is written and read back with the official ``mcap`` reader;
each Foxglove channel's schema is compared with the ``foxglove-sdk`` package's, and every
message is parsed with ``protobuf`` from that schema's ``FileDescriptorSet`` (unknown fields or
wrong types fail to parse). The content is checked against Phalanx's own truth channel.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from phalanx.wire import keys

fg = pytest.importorskip("foxglove.messages")
pytest.importorskip("google.protobuf")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

EPOCH_NS = 1767225600 * 10**9


def parser(schema_name: str, data: bytes):
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("fox") / "run.mcap"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "sim",
            "--duration",
            "3",
            "--scans",
            "--out",
            str(out),
            "--no-figures",
            "--no-progress",
            "--set",
            "script=[]",
            "--set",
            'obstacles=[{type="circle", center_m=[3.0, 0.0], radius_m=0.3}]',
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return out


def read(path):
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((schema, channel, message))
    return out


EXPECTED = {
    "tf": "FrameTransforms",
    "poses": "PosesInFrame",
    "formation": "SceneUpdate",
    "log": "Log",
    "scan/1": "LaserScan",
    "scan/4": "LaserScan",
}


def test_foxglove_channels_match_the_published_schemas_and_parse(recording):
    by_topic = read(recording)
    for name, cls_name in EXPECTED.items():
        topic = f"/phalanx/paper/{name}"
        assert topic in by_topic, (topic, sorted(by_topic))
        published = getattr(fg, cls_name).get_schema()
        schema, channel, _ = by_topic[topic][0]
        assert channel.message_encoding == "protobuf"
        assert (schema.name, schema.encoding, schema.data) == (
            published.name,
            published.encoding,
            bytes(published.data),
        )
        cls = parser(schema.name, schema.data)
        for _, _, message in by_topic[topic]:
            parsed = cls.FromString(message.data)
            assert parsed.ByteSize() == len(message.data)  # no unknown fields: everything is in the schema
    # every Phalanx message still has its JSON channel
    assert keys.truth("paper") in by_topic and keys.telemetry("paper", 1) in by_topic


def test_foxglove_content_matches_the_recorded_truth(recording):
    import json

    by_topic = read(recording)
    truth = {m.log_time: json.loads(m.data) for _, _, m in by_topic[keys.truth("paper")]}
    tf_cls = parser("foxglove.FrameTransforms", by_topic["/phalanx/paper/tf"][0][0].data)
    checked = 0
    for _, _, m in by_topic["/phalanx/paper/tf"]:
        tr = truth[m.log_time]
        msg = tf_cls.FromString(m.data)
        assert [t.child_frame_id for t in msg.transforms] == ["robot_1", "robot_2", "robot_3", "robot_4"]
        for i, t in enumerate(msg.transforms):
            assert t.parent_frame_id == "world"
            assert (t.translation.x, t.translation.y) == pytest.approx(tr["positions"][2 * i : 2 * i + 2], abs=1e-6)
            assert 2 * math.atan2(t.rotation.z, t.rotation.w) == pytest.approx(tr["headings"][i], abs=1e-6)
            assert t.timestamp.seconds * 10**9 + t.timestamp.nanos == m.log_time
        checked += 1
    assert checked == len(by_topic[keys.truth("paper")])
    scene_cls = parser("foxglove.SceneUpdate", by_topic["/phalanx/paper/formation"][0][0].data)
    times = [m.log_time for _, _, m in by_topic["/phalanx/paper/formation"]]
    assert np.min(np.diff(times)) >= 1e8 - 1  # at most 10 Hz
    scene = scene_cls.FromString(by_topic["/phalanx/paper/formation"][-1][2].data)
    ents = {e.id: e for e in scene.entities}
    assert set(ents) == {"robots", "edges", "desired_shape", "obstacles"}
    assert len(ents["robots"].cubes) == 4 and [t.text for t in ents["robots"].texts] == ["1", "2", "3", "4"]
    assert len(ents["edges"].lines) == 5 and len(ents["obstacles"].cylinders) == 1
    tr = truth[times[-1]]
    p = np.array(tr["positions"]).reshape(-1, 2)
    err12 = np.linalg.norm(p[0] - p[1]) - 1.0
    line = ents["edges"].lines[0]
    assert (line.points[0].x, line.points[1].x) == pytest.approx((p[0][0], p[1][0]), abs=1e-6)
    green_to_red = abs(err12) / 0.06
    assert (line.color.g > line.color.r) == (green_to_red < 0.75)
    logs = [parser("foxglove.Log", s.data).FromString(m.data) for s, _, m in by_topic["/phalanx/paper/log"]]
    assert logs[0].message.startswith("world: fleet=paper") and logs[0].name == "world"
    assert any(entry.name == "operator" for entry in logs)
    scan_cls = parser("foxglove.LaserScan", by_topic["/phalanx/paper/scan/1"][0][0].data)
    scans = {m.log_time: json.loads(m.data) for _, _, m in by_topic[keys.scan("paper", 1)]}
    for _, _, m in by_topic["/phalanx/paper/scan/1"][:5]:
        ls, raw = scan_cls.FromString(m.data), scans[m.log_time]
        assert ls.frame_id == "robot_1" and len(ls.ranges) == len(raw["ranges"])
        assert ls.start_angle == pytest.approx(raw["angle_min"])
        r = np.array(raw["ranges"])
        np.testing.assert_allclose(np.array(ls.ranges)[r > 0], r[r > 0])
        assert np.all(np.isinf(np.array(ls.ranges)[r == 0]))


def test_sim_recordings_use_the_scenario_epoch_for_log_and_publish_time(recording):
    with open(recording, "rb") as f:
        for _, _, m in make_reader(f).iter_messages():
            assert EPOCH_NS <= m.log_time <= EPOCH_NS + 4 * 10**9
            assert m.publish_time == m.log_time
