"""McapRecorder writes standard MCAP (json + jsonschema); read_recording gets the arrays back."""

from __future__ import annotations

import json

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from phalanx.errors import InputError, WireError
from phalanx.recording import McapRecorder, RecordingBuilder, codec, read_recording
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import ScenarioFile
from phalanx.wire import keys
from phalanx.wire.messages import (
    MESSAGE_TYPES,
    FleetShape,
    OperatorCommand,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    VelocityCommand,
    WorldMeta,
    pack_f32,
)
from tests.recording import synthetic

FLOAT32_FIELDS = {
    Scan: {"ranges"},
    RangeBearing: {"ranges", "bearings"},
    VelocityCommand: set(),
    OperatorCommand: {"sigma_translation", "sigma_rotation", "sigma_scaling"},
    Telemetry: {"ranges", "bearings", "errors", "muhat"},
    Truth: {"positions", "headings", "velocities"},
    WorldMeta: set(),
    FleetShape: {"shape", "distances"},
}


def test_float32_fields_come_from_the_annotations():
    for cls in MESSAGE_TYPES:
        assert set(codec.float32_fields(cls)) == FLOAT32_FIELDS[cls]


def test_schemas_describe_float32_fields_as_number_arrays():
    for cls in MESSAGE_TYPES:
        schema = codec.json_schema(cls)
        assert schema["type"] == "object"
        assert schema["properties"]["type"] == {"enum": [codec.message_tag(cls)]}
        for name in FLOAT32_FIELDS[cls]:
            assert schema["properties"][name]["type"] == "array"
            assert schema["properties"][name]["items"] == {"type": "number"}
        assert "$ref" not in json.dumps(schema)


def test_json_codec_round_trips_every_float32_exactly():
    values = np.random.default_rng(3).normal(size=50).astype(np.float32)
    msg = Scan(
        robot=2, seq=7, stamp=1.25, angle_min=-3.1, angle_increment=0.01, sweep_period=0.2, ranges=values.tobytes()
    )
    data = codec.encode_json(msg)
    obj = json.loads(data)
    assert obj["type"] == "scan"
    assert isinstance(obj["ranges"], list) and all(isinstance(v, float) for v in obj["ranges"])
    assert codec.decode_json(data) == msg


def test_bad_json_message_is_a_wire_error():
    with pytest.raises(WireError, match="ranges"):
        codec.decode_json(
            b'{"type":"scan","robot":1,"seq":1,"stamp":0,"angle_min":0,"angle_increment":1,'
            b'"sweep_period":0.2,"ranges":"AAAA"}'
        )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    run = synthetic.build()
    synthetic.record(path, run)
    return path, run


def test_plain_mcap_reader_sees_json_channels_with_jsonschema(recorded):
    path, run = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        topics = {c.topic for c in summary.channels.values()}
        assert (
            keys.telemetry("paper", 3) in topics
            and keys.truth("paper") in topics
            and keys.world_meta("paper") in topics
        )
        for channel in summary.channels.values():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            json.loads(schema.data)
        count = 0
        for schema, _channel, message in reader.iter_messages():
            obj = json.loads(message.data)
            props = json.loads(schema.data)["properties"]
            assert set(obj) <= set(props)
            for name, prop in props.items():
                if prop.get("type") == "array" and prop.get("items") == {"type": "number"}:
                    assert all(isinstance(v, (int, float)) for v in obj[name])
            count += 1
    assert count == len(run.messages)


def test_read_recording_returns_truth_telemetry_and_scenario(recorded):
    path, run = recorded
    rec = read_recording(path)
    assert rec.complete and not rec.truncated and rec.problems == []
    assert rec.fleet == "paper"
    assert rec.scenario == run.scenario
    assert rec.robots == [1, 2, 3, 4]
    assert rec.time_origin_ns == 0
    assert rec.duration_s == pytest.approx(13.0, abs=1e-3)
    np.testing.assert_allclose(rec.truth.t, run.truth_t)
    assert rec.truth.positions.shape == (len(run.truth_t), 4, 2)
    np.testing.assert_allclose(rec.truth.positions, run.positions, atol=1e-6)
    assert rec.truth.velocities.shape == (len(run.truth_t), 4, 2)
    assert rec.truth.headings.shape == (len(run.truth_t), 4)
    tel = rec.telemetry[2]
    assert tel.neighbors == [1, 3, 4]
    assert len(tel) == 66
    np.testing.assert_allclose(tel.t, np.arange(66) * 0.2 + 2e-6, atol=1e-9)
    np.testing.assert_allclose(tel.stamp, 2000.0 + 1.01 * np.arange(66) * 0.2)
    np.testing.assert_allclose(tel.errors[:, tel.column(4)], synthetic.tel_error(2, 4), rtol=1e-6)
    assert tel.estimates[0].tolist() == [False, True, True]
    np.testing.assert_allclose(tel.vx, 0.02)
    assert tel.received["scan/2"][-1] == 66
    assert tel.dropped[-1] == 2
    lost = rec.telemetry[3].tracked[:, rec.telemetry[3].column(2)]
    assert (~lost).sum() == 10
    assert len(rec.commands[4]) == 66 and rec.commands[4].vy[0] == pytest.approx(-0.04)
    assert rec.scans == {}
    assert keys.scan("paper", 1) not in rec.message_counts


def test_scans_are_read_on_request_and_skipped_by_the_recorder(recorded, tmp_path):
    path, run = recorded
    rec = read_recording(path, include_scans=True)
    assert rec.message_counts[keys.scan("paper", 1)] == 7
    t, scan = rec.scans[1][1]
    assert isinstance(scan, Scan) and scan.seq == 10 and t == pytest.approx(2.0, abs=1e-5)
    lean = tmp_path / "lean.mcap"
    with McapRecorder(lean, "paper", include_scans=False) as r:
        run.write(r)
        assert r.messages_skipped == 28
    assert not any("/scan/" in topic for topic in read_recording(lean).message_counts)


def test_telemetry_is_aligned_to_truth_by_log_time_in_wall_clock_recordings(tmp_path):
    epoch = 1_700_000_000_000_000_000
    run = synthetic.build(epoch_ns=epoch, truth_latency_ns=2_000_000, scans=False)
    path = tmp_path / "wall.mcap"
    synthetic.record(path, run)
    rec = read_recording(path)
    assert rec.time_origin_ns == epoch + 2_000_000
    np.testing.assert_allclose(rec.truth.t, run.truth_t)
    np.testing.assert_allclose(rec.telemetry[1].t, np.arange(66) * 0.2 - 0.002 + 1e-6, atol=1e-9)


def test_latest_world_meta_gives_the_scenario(tmp_path):
    a = synthetic.scenario()
    b = resolve(ScenarioFile(seed=9))
    path = tmp_path / "meta.mcap"
    with McapRecorder(path, "paper") as rec:
        for ns, scn in ((0, a), (10, b)):
            rec.write(
                keys.world_meta("paper"),
                WorldMeta(fleet="paper", stamp=0.0, sensor="lidar", scenario_json=msgspec.json.encode(scn).decode()),
                ns,
            )
    assert read_recording(path).scenario == b


def test_recorder_rejects_keys_that_do_not_fit(tmp_path):
    cmd = VelocityCommand(robot=2, seq=1, stamp=0.0, vx=0.0, vy=0.0)
    with McapRecorder(tmp_path / "x.mcap", "paper") as rec:
        with pytest.raises(WireError, match="does not match the key"):
            rec.write(keys.cmd("paper", 3), cmd, 0)
        with pytest.raises(WireError, match="fleet"):
            rec.write(keys.cmd("other", 2), cmd, 0)
        with pytest.raises(WireError, match="carry"):
            rec.write(keys.telemetry("paper", 2), cmd, 0)
        with pytest.raises(WireError, match="Phalanx key"):
            rec.write("phalanx/paper/nothing", cmd, 0)
        assert rec.write(keys.cmd("paper", 2), cmd, 5)
    with pytest.raises(InputError, match="flush_interval_s"):
        McapRecorder(tmp_path / "y.mcap", "paper", flush_interval_s=0)


def test_reader_rejects_files_that_are_not_mcap(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="not an MCAP"):
        read_recording(bad)
    with pytest.raises(InputError, match="does not exist"):
        read_recording(tmp_path / "missing.mcap")


def test_operator_commands_are_read_per_robot(tmp_path):
    op = OperatorCommand(
        robot=1,
        seq=3,
        neighbors=[2, 4],
        sigma_translation=pack_f32([0.1, 0.2]),
        sigma_rotation=pack_f32([0.0, 0.0]),
        sigma_scaling=pack_f32([0.0, 0.0]),
        scale=1.0,
        scale_target=1.5,
        scale_rate=0.1,
        label="grow",
    )
    run = synthetic.build(scans=False, op_messages=[(2.0, op), (3.0, op)])
    path = tmp_path / "op.mcap"
    synthetic.record(path, run)
    series = read_recording(path).operator[1]
    assert series.seq.tolist() == [3, 3]
    np.testing.assert_allclose(series.t, [2.0, 3.0], atol=1e-8)
    assert series.labels == ["grow", "grow"] and series.messages[0] == op
    np.testing.assert_allclose(series.scale_target, 1.5)


@pytest.mark.slow
def test_messages_validate_against_their_schemas_when_jsonschema_is_installed(recorded):
    jsonschema = pytest.importorskip("jsonschema")
    path, _ = recorded
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages():
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))


def test_telemetry_columns_follow_each_rows_neighbours():
    """A robot's telemetry rows are placed by neighbour id, also when its neighbour list changes
    order or members, and a row whose array does not fit its neighbours leaves NaN (checked
    against the rows themselves, one cell at a time)."""

    def tel(k: int, nbs: list[int], ranges: list[float], tracked: list[bool]) -> Telemetry:
        return Telemetry(
            robot=1,
            seq=k,
            stamp=0.2 * k,
            tick_period=0.2,
            compute_time=0.0,
            scan_seq=k,
            scan_age=0.0,
            neighbors=nbs,
            ranges=pack_f32(ranges),
            bearings=pack_f32([0.1 * j for j in nbs]),
            errors=pack_f32([0.0] * len(nbs)),
            muhat=pack_f32([0.0] * len(nbs)),
            estimates=[j == 2 for j in nbs],
            tracked=tracked,
            scale=1.0,
            vx=0.0,
            vy=0.0,
        )

    rows = [
        tel(0, [2, 3], [1.0, 1.5], [True, True]),
        tel(1, [3, 2], [1.6, 1.1], [True, False]),
        tel(2, [2, 3, 4], [1.2, 1.7, 2.0], [True, True, True]),
        tel(3, [2, 3], [1.3], [True]),  # arrays one short: nothing of this row is placed
        tel(4, [2, 3], [1.4, 1.8], [False, True]),
    ]
    builder = RecordingBuilder()
    for k, m in enumerate(rows):
        builder.add(keys.telemetry("t", 1), 1_000_000_000 + k * 200_000_000, m)
    series = builder.build("mem.mcap", "t").telemetry[1]
    assert series.neighbors == [2, 3, 4]
    for row, m in enumerate(rows):
        values = np.frombuffer(m.ranges, dtype="<f4")
        for col, j in enumerate(series.neighbors):
            if j in m.neighbors and len(values) == len(m.neighbors):
                assert series.ranges[row, col] == values[m.neighbors.index(j)]
                assert series.bearings[row, col] == np.float32(0.1 * j)
                assert series.estimates[row, col] == (j == 2)
            else:
                assert np.isnan(series.ranges[row, col])
            if j in m.neighbors and len(m.tracked) == len(m.neighbors):
                assert series.tracked[row, col] == m.tracked[m.neighbors.index(j)]
            else:
                assert not series.tracked[row, col]
