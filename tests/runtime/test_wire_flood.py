"""Bad wire input: a privileged client floods every key of a running fleet with garbage and with
valid-looking but wrong messages; every process stays up and counts what it dropped.

The fleet's router is the generated one plus one extra user, ``flooder``, allowed to put on every
key of the fleet (no real user can). The payloads: random bytes, empty, truncated MessagePack,
2 MB blobs, the right schema on the wrong key kind, a robot id that does not match its key, NaN
and infinite floats, float32 arrays of the wrong length, unknown tags and fields.
"""

from __future__ import annotations

import json
import re
import secrets
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh

from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import OperatorCommand, Scan, Telemetry, Truth, VelocityCommand, pack_f32
from tests.runtime.helpers import free_port, wait_for_recording

pytestmark = pytest.mark.multiprocess

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
FLOOD_S = 6.0
BOUND_S = 60.0
"""Bound on the waits for the fleet to show up and for the drops to be reported (seconds on an
idle machine)."""


def privileged_router(fleet, path: Path) -> tuple[Path, dict]:
    """The fleet's router config plus user ``flooder`` who may put anywhere in the fleet."""
    run = fleet.run
    password = secrets.token_urlsafe(16)
    dictionary = path / "usrpwd-flood.txt"
    dictionary.write_text(run.dictionary_file.read_text() + f"flooder:{password}\n")
    dictionary.chmod(0o600)
    cfg = runtime_session.router_config(run, dictionary_file=dictionary)
    acl = cfg["access_control"]
    acl["rules"].append(
        {
            "id": "flooder-put",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [keys.everything(run.fleet)],
        }
    )
    acl["subjects"].append({"id": "flooder", "usernames": ["flooder"]})
    acl["policies"].append({"id": "flooder", "rules": ["flooder-put"], "subjects": ["flooder"]})
    conf = path / "router-flood.json5"
    conf.write_text(json.dumps(cfg, indent=2))
    creds = runtime_session.Credentials(user="flooder", password=password, fleet=run.fleet, endpoint=run.endpoint)
    return conf, runtime_session.client_config_dict(creds)


def bad_payloads(fleet: str, kind: str, robot: int | None, rng: np.random.Generator) -> list[bytes]:
    """Garbage and valid-looking but wrong messages for one key."""
    other = 2 if robot == 1 else 1
    r = robot or 1
    nan = float("nan")
    out = [
        b"",
        b"\xc1",
        rng.bytes(int(rng.integers(1, 300))),
        msgspec.msgpack.encode({"type": "scan"}),
        msgspec.msgpack.encode({"type": "nope", "robot": r}),
        msgspec.msgpack.encode([1, 2, 3]),
        b"\x00" * (2 << 20),
    ]
    scan = Scan(
        robot=r,
        seq=1,
        stamp=1.0,
        angle_min=0.0,
        angle_increment=0.0174,
        sweep_period=0.2,
        ranges=pack_f32(np.ones(360)),
    )
    cmd = VelocityCommand(robot=r, seq=1, stamp=1.0, vx=0.0, vy=0.0)
    op = OperatorCommand(
        robot=r,
        seq=2**40,
        neighbors=[other],
        sigma_translation=pack_f32([0.5]),
        sigma_rotation=pack_f32([0.0]),
        sigma_scaling=pack_f32([0.0]),
    )
    out += [
        encode(msgspec.structs.replace(scan, robot=other)),  # mislabelled
        encode(msgspec.structs.replace(scan, stamp=nan)),  # NaN
        encode(msgspec.structs.replace(scan, ranges=b"\x00" * 7)),  # not float32
        encode(msgspec.structs.replace(scan, ranges=pack_f32([nan] * 360))),
        encode(msgspec.structs.replace(cmd, vx=nan)),
        encode(msgspec.structs.replace(cmd, vy=float("inf"))),
        encode(msgspec.structs.replace(cmd, robot=other)),
        encode(msgspec.structs.replace(op, robot=other)),
        encode(msgspec.structs.replace(op, sigma_rotation=pack_f32([0.0, 1.0, 2.0]))),  # wrong length
        encode(op),  # neighbours this robot does not have
        encode(Truth(stamp=1.0, positions=b"\x01", headings=b"", velocities=b"")),
        encode(
            Telemetry(
                robot=r,
                seq=1,
                stamp=nan,
                tick_period=0.2,
                compute_time=0.0,
                scan_seq=0,
                scan_age=0.0,
                neighbors=[other],
                ranges=b"",
                bearings=b"",
                errors=b"",
                muhat=b"",
                estimates=[],
                tracked=[],
                scale=1.0,
                vx=0.0,
                vy=0.0,
            )
        ),
    ]
    return out


@pytest.fixture(scope="module")
def flooded(tmp_path_factory):
    from phalanx.recording import read_recording
    from phalanx.runtime.launcher import Fleet

    tmp = tmp_path_factory.mktemp("flood")
    fleet = Fleet(SCENARIO, [], port=free_port(), run_dir=tmp / "run", include_scans=False, play_script=False)
    conf, flooder = privileged_router(fleet, tmp)
    fleet.router_config = conf
    sent = 0
    try:
        fleet.start()
        robots = fleet.robots
        # the fleet is up once its recording holds truth and every robot's telemetry
        up = wait_for_recording(
            fleet.record, lambda rec: len(rec.truth) > 0 and all(r in rec.telemetry for r in robots), BOUND_S
        )
        assert up, "the fleet never showed up in its recording"
        rng = np.random.default_rng(3)
        fleet_name = fleet.scenario.fleet
        targets = [(keys.robot_key(fleet_name, kind, r), kind, r) for kind in keys.PER_ROBOT for r in fleet.robots]
        targets += [(keys.truth(fleet_name), "truth", None), (keys.world_meta(fleet_name), "world/meta", None)]
        with zenoh.open(zenoh.Config.from_json5(json.dumps(flooder))) as session:
            end = time.monotonic() + FLOOD_S
            while time.monotonic() < end:
                for key, kind, r in targets:
                    for payload in bad_payloads(fleet_name, kind, r, rng):
                        if len(payload) > 100_000 and rng.random() > 0.05:
                            continue  # a few big ones, not a gigabyte
                        session.put(key, payload)
                        sent += 1
                time.sleep(0.05)  # the flood's pace: rounds of every bad payload on every key
        # every agent and the world have reported their drops since (what the tests below check)
        wait_for_recording(fleet.record, lambda rec: reported_drops(rec, robots), BOUND_S)
        died = fleet.check()
        alive = {n: c.alive() for n, c in fleet.children.items()}
    finally:
        fleet.stop()
    return fleet, read_recording(fleet.record), sent, died, alive


def reported_drops(rec, robots) -> bool:
    """Every robot's telemetry and the truth count more than 50 dropped messages."""
    if not rec.truth.dropped.size or rec.truth.dropped[-1] <= 50:
        return False
    return all(r in rec.telemetry and rec.telemetry[r].dropped[-1] > 50 for r in robots)


def test_every_process_stays_up(flooded):
    fleet, _, sent, died, alive = flooded
    assert sent > 1000
    assert not died, [c.name for c in died]
    assert all(alive.values()), alive
    assert not fleet.unclean(), fleet.stop_lines()


def test_agents_count_what_they_dropped_and_keep_ticking(flooded):
    fleet, rec, *_ = flooded
    for r in fleet.robots:
        tel = rec.telemetry[r]
        assert tel.dropped[-1] > 50, f"agent {r} counted {tel.dropped[-1]} drops"
        assert set(tel.received) <= {f"scan/{r}", f"op/{r}"}
        rate = (len(tel) - 1) / ((tel.log_time_ns[-1] - tel.log_time_ns[0]) / 1e9)
        assert rate > 4.0, f"agent {r} slowed to {rate:.1f} Hz"


def test_world_counts_what_it_dropped_and_keeps_its_rate(flooded):
    fleet, rec, *_ = flooded
    assert rec.truth.dropped[-1] > 50
    t = rec.truth.t
    assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(fleet.scenario.world.truth_rate_hz, rel=0.1)


def test_operator_keeper_and_recorder_count_what_they_dropped(flooded):
    fleet, *_ = flooded
    keeper = (fleet.logs / "operator.log").read_text()
    m = re.search(r"operator keeper stopped republished=(\d+) dropped=(\d+)", keeper)
    assert m and int(m.group(2)) > 50, keeper[-2000:]
    recorder = (fleet.logs / "recorder.log").read_text()
    m = re.search(r"recorder stopped received=\d+ written=\d+ dropped=(\d+)", recorder)
    assert m and int(m.group(1)) > 50, recorder[-2000:]


def test_drops_are_logged_at_a_limited_rate(flooded):
    fleet, *_ = flooded
    for name in ("world", "agent-1"):
        lines = [ln for ln in (fleet.logs / f"{name}.log").read_text().splitlines() if "dropped message" in ln]
        assert lines, f"{name} logged no drops"
        assert len(lines) < 12 * (FLOOD_S / 5.0 + 2), f"{name} logged {len(lines)} drop lines"
