"""phalanx.wire.codec: valid messages pass; every kind of bad message is dropped and counted."""

from __future__ import annotations

import logging
import math

import msgspec
import numpy as np
import pytest

from phalanx.wire import codec, keys
from phalanx.wire.messages import (
    OperatorCommand,
    RangeBearing,
    Scan,
    ScanMessage,
    Truth,
    VelocityCommand,
    WorldMeta,
    pack_f32,
)
from tests.factories import telemetry

FLEET = "paper"


def scan(robot=2, beams=360, ranges=None, **kw):
    r = pack_f32(np.full(beams, 1.5) if ranges is None else ranges) if not isinstance(ranges, bytes) else ranges
    fields = dict(
        robot=robot,
        seq=1,
        stamp=12.5,
        angle_min=-math.pi,
        angle_increment=2 * math.pi / beams,
        sweep_period=0.2,
        ranges=r,
    )
    return Scan(**{**fields, **kw})


def range_bearing(robot=2, neighbors=(1, 3), **kw):
    fields = dict(
        robot=robot,
        seq=1,
        stamp=1.0,
        neighbors=list(neighbors),
        ranges=pack_f32(np.ones(len(neighbors))),
        bearings=pack_f32(np.zeros(len(neighbors))),
    )
    return RangeBearing(**{**fields, **kw})


def command(robot=2, **kw):
    return VelocityCommand(**{**dict(robot=robot, seq=7, stamp=36001.25, vx=0.1, vy=-0.2), **kw})


def operator(robot=2, neighbors=(1, 3, 4), **kw):
    z = pack_f32(np.zeros(len(neighbors)))
    fields = dict(
        robot=robot,
        seq=3,
        neighbors=list(neighbors),
        sigma_translation=z,
        sigma_rotation=z,
        sigma_scaling=z,
        scale=1.0,
        label="hold",
    )
    return OperatorCommand(**{**fields, **kw})


def truth(n=4, **kw):
    fields = dict(
        stamp=3.0,
        positions=pack_f32(np.zeros(2 * n)),
        headings=pack_f32(np.zeros(n)),
        velocities=pack_f32(np.zeros(2 * n)),
    )
    return Truth(**{**fields, **kw})


def meta(**kw):
    return WorldMeta(**{**dict(fleet=FLEET, stamp=0.0, sensor="lidar", scenario_json="{}"), **kw})


VALID = [
    (keys.scan(FLEET, 2), scan()),
    (keys.scan(FLEET, 2), range_bearing()),
    (keys.cmd(FLEET, 2), command()),
    (keys.op(FLEET, 2), operator()),
    (keys.telemetry(FLEET, 2), telemetry(2, (1, 3))),
    (keys.truth(FLEET), truth()),
    (keys.world_meta(FLEET), meta()),
]


@pytest.mark.parametrize("key,msg", VALID, ids=[type(m).__name__ for _, m in VALID])
def test_valid_messages_round_trip(key, msg):
    kind = keys.parse(key)[1]
    for decoder in (codec.decoder_for_kind(kind, FLEET), codec.any_decoder(FLEET)):
        assert decoder.decode(key, codec.encode(msg)) == msg
        assert decoder.dropped == 0 and decoder.decoded == 1


def test_decode_accepts_bytes_like_and_zbytes_like_payloads():
    d = codec.decoder_for_kind("cmd", FLEET)
    data = codec.encode(command())

    class ZBytesLike:
        def to_bytes(self):
            return data

    assert d.decode(keys.cmd(FLEET, 2), bytearray(data)) == command()
    assert d.decode(keys.cmd(FLEET, 2), memoryview(data)) == command()
    assert d.decode(keys.cmd(FLEET, 2), ZBytesLike()) == command()


def _forge(msg, **fields) -> bytes:
    """A message's encoding with fields changed or added (what the Struct itself would refuse)."""
    d = msgspec.structs.asdict(msg)
    d.update(fields)
    d["type"] = msg.__struct_config__.tag
    return msgspec.msgpack.encode(d)


BAD = [
    ("garbage", keys.cmd(FLEET, 2), "cmd", b"\xc1\xc1\xc1 not msgpack", "undecodable"),
    ("empty", keys.cmd(FLEET, 2), "cmd", b"", "undecodable"),
    ("truncated", keys.telemetry(FLEET, 2), "telemetry", codec.encode(telemetry(2, (1, 3)))[:-7], "undecodable"),
    ("not_a_map", keys.cmd(FLEET, 2), "cmd", msgspec.msgpack.encode([1, 2, 3]), "schema"),
    ("wrong_type", keys.cmd(FLEET, 2), "cmd", codec.encode(operator()), "schema"),
    ("missing_field", keys.cmd(FLEET, 2), "cmd", msgspec.msgpack.encode({"type": "cmd", "robot": 2}), "schema"),
    ("unknown_field", keys.cmd(FLEET, 2), "cmd", _forge(command(), extra=1), "schema"),
    ("field_type", keys.cmd(FLEET, 2), "cmd", _forge(command(), vx="fast"), "schema"),
    ("nan_scalar", keys.cmd(FLEET, 2), "cmd", codec.encode(command(vx=float("nan"))), "non_finite"),
    ("inf_scalar", keys.cmd(FLEET, 2), "cmd", codec.encode(command(stamp=float("inf"))), "non_finite"),
    ("nan_default_field", keys.op(FLEET, 2), "op", codec.encode(operator(scale_rate=float("-inf"))), "non_finite"),
    (
        "nan_in_f32_array",
        keys.scan(FLEET, 2),
        "scan",
        codec.encode(scan(ranges=np.r_[np.ones(359), np.nan])),
        "non_finite",
    ),
    (
        "inf_in_truth",
        keys.truth(FLEET),
        "truth",
        codec.encode(truth(positions=pack_f32([0, 0, np.inf, 0, 0, 0, 0, 0]))),
        "non_finite",
    ),
    ("f32_not_multiple_of_4", keys.scan(FLEET, 2), "scan", codec.encode(scan(ranges=b"\x00" * 6)), "bad_array"),
    (
        "telemetry_array_length",
        keys.telemetry(FLEET, 2),
        "telemetry",
        codec.encode(telemetry(2, (1, 3), muhat=pack_f32([0.0]))),
        "bad_array",
    ),
    (
        "telemetry_flags_length",
        keys.telemetry(FLEET, 2),
        "telemetry",
        codec.encode(telemetry(2, (1, 3), tracked=[True])),
        "bad_array",
    ),
    (
        "operator_sigma_length",
        keys.op(FLEET, 2),
        "op",
        codec.encode(operator(sigma_rotation=pack_f32([0.0, 1.0]))),
        "bad_array",
    ),
    (
        "range_bearing_length",
        keys.scan(FLEET, 2),
        "scan",
        codec.encode(range_bearing(bearings=pack_f32([0.0]))),
        "bad_array",
    ),
    (
        "truth_positions_length",
        keys.truth(FLEET),
        "truth",
        codec.encode(truth(positions=pack_f32(np.zeros(7)))),
        "bad_array",
    ),
    ("neighbor_is_self", keys.op(FLEET, 2), "op", codec.encode(operator(neighbors=(1, 2, 3))), "bad_neighbors"),
    (
        "neighbor_twice",
        keys.telemetry(FLEET, 2),
        "telemetry",
        codec.encode(telemetry(2, (1, 1))),
        "bad_neighbors",
    ),
    ("id_not_matching_key", keys.cmd(FLEET, 3), "cmd", codec.encode(command(robot=2)), "robot_mismatch"),
    ("scan_for_other_robot", keys.scan(FLEET, 1), "scan", codec.encode(scan(robot=2)), "robot_mismatch"),
    ("other_fleet_key", keys.cmd("other", 2), "cmd", codec.encode(command()), "wrong_fleet"),
    ("other_fleet_meta", keys.world_meta(FLEET), "world/meta", codec.encode(meta(fleet="other")), "wrong_fleet"),
    ("bad_key", "phalanx/paper/cmd/two", "cmd", codec.encode(command()), "bad_key"),
    ("not_phalanx_key", "demo/example", "cmd", codec.encode(command()), "bad_key"),
    ("oversize", keys.scan(FLEET, 2), "scan", codec.encode(scan(beams=300_000)), "oversize"),
]


@pytest.mark.parametrize("name,key,kind,payload,reason", BAD, ids=[b[0] for b in BAD])
def test_bad_messages_are_dropped_and_counted(name, key, kind, payload, reason):
    d = codec.decoder_for_kind(kind, FLEET)
    assert d.decode(key, payload) is None
    assert d.stats.counts == {reason: 1}
    assert d.dropped == 1 and d.decoded == 0
    a = codec.any_decoder(FLEET)
    assert a.decode(key, payload) is None and a.dropped == 1


def test_valid_message_on_the_wrong_kind_of_key_is_dropped():
    a = codec.any_decoder(FLEET)
    assert a.decode(keys.scan(FLEET, 2), codec.encode(command())) is None
    assert a.decode(keys.truth(FLEET), codec.encode(meta())) is None
    assert a.stats.counts == {"wrong_kind": 2}


def test_optional_fleet_size_checks():
    d = codec.Decoder(Truth, FLEET, robots=3)
    assert d.decode(keys.truth(FLEET), codec.encode(truth(n=3))) is not None
    assert d.decode(keys.truth(FLEET), codec.encode(truth(n=4))) is None
    s = codec.Decoder(ScanMessage, FLEET, beams=360)
    assert s.decode(keys.scan(FLEET, 2), codec.encode(scan(beams=360))) is not None
    assert s.decode(keys.scan(FLEET, 2), codec.encode(scan(beams=359))) is None
    assert d.stats.counts == s.stats.counts == {"bad_array": 1}


def test_size_limit_is_configurable():
    d = codec.decoder_for_kind("scan", FLEET, max_bytes=1000)
    assert d.decode(keys.scan(FLEET, 2), codec.encode(scan(beams=100))) is not None
    assert d.decode(keys.scan(FLEET, 2), codec.encode(scan(beams=360))) is None
    assert d.stats.counts == {"oversize": 1}


def test_decode_never_raises_on_hostile_payloads():
    rng = np.random.default_rng(7)
    d = codec.any_decoder(FLEET)
    valid = [codec.encode(m) for _, m in VALID]
    hostile = [object(), None, 42, "text"]
    for _ in range(500):
        base = valid[rng.integers(len(valid))]
        cut = bytearray(base[: rng.integers(len(base) + 1)])
        for _ in range(rng.integers(4)):
            if cut:
                cut[rng.integers(len(cut))] = rng.integers(256)
        hostile.append(bytes(cut))
    for payload in hostile:
        for key in (keys.scan(FLEET, 2), keys.telemetry(FLEET, 2), keys.truth(FLEET)):
            d.decode(key, payload)  # must not raise
    assert d.dropped > 0
    assert d.stats.counts.get("invalid", 0) == 4 * 3  # the non-bytes objects


def test_shared_stats_add_up_across_decoders():
    stats = codec.DropStats()
    scans = codec.decoder_for_kind("scan", FLEET, stats=stats)
    ops = codec.decoder_for_kind("op", FLEET, stats=stats)
    scans.decode(keys.scan(FLEET, 2), b"\xc1junk")
    ops.decode(keys.op(FLEET, 2), b"\xc1junk")
    assert stats.total == 2 and scans.dropped == ops.dropped == 2


def test_drop_logging_is_rate_limited_per_reason(caplog):
    now = [100.0]
    d = codec.decoder_for_kind("cmd", FLEET, clock=lambda: now[0], log_interval_s=5.0)
    key = keys.cmd(FLEET, 2)
    with caplog.at_level(logging.WARNING, logger="phalanx.wire.codec"):
        for _ in range(50):
            d.decode(key, b"\xc1junk")
        d.decode(key, codec.encode(command(vx=float("nan"))))
        now[0] += 5.1
        d.decode(key, b"\xc1junk")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3, lines
    assert lines[0].startswith("dropped message reason=undecodable key=phalanx/paper/cmd/2")
    assert "reason=non_finite" in lines[1]
    assert lines[2].endswith("suppressed=49")
    assert d.stats.counts == {"undecodable": 51, "non_finite": 1}


def test_decoder_rejects_non_message_types():
    with pytest.raises(TypeError, match="not a wire message"):
        codec.Decoder(dict, FLEET)
    with pytest.raises(ValueError, match="unknown key kind"):
        codec.decoder_for_kind("telemetria", FLEET)
