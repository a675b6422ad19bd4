"""The RPLIDAR driver against the protocol document and against a pty emulator of the device:
health and info, good revolutions, corrupted nodes, a stalled stream, an unplugged cable, and a
revolution that goes through the agent's perception as the world's own scan does."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from phalanx.agents.inputs import LINK_LOST, LINK_OK, LINK_WAITING, LidarSweep
from phalanx.agents.tracker import Perception
from phalanx.clock import WallClock
from phalanx.devices import rplidar
from phalanx.runtime.serial_port import RplidarReader
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.load import load_scenario
from phalanx.world.lidar import ray_circles
from tests.devices.emulators import RplidarEmulator, circle_at
from tests.runtime.helpers import CONDITION_BOUND_S, wait_until

# ------------------------------------------------------------------ the protocol, by hand


def test_requests_are_the_documented_bytes():
    assert rplidar.request(rplidar.SCAN) == bytes.fromhex("a5 20")
    assert rplidar.request(rplidar.STOP) == bytes.fromhex("a5 25")
    # SET_MOTOR_PWM 660 = 0x0294: A5 F0 02 94 02, checksum A5^F0 = 55, ^02 = 57, ^94 = C3, ^02 = C1
    assert rplidar.motor_pwm_request(660) == bytes.fromhex("a5 f0 02 94 02 c1")
    with pytest.raises(ValueError, match="outside 0-1023"):
        rplidar.motor_pwm_request(2000)


def test_descriptors_info_and_health_parse():
    d = rplidar.parse_descriptor(bytes.fromhex("a5 5a 05 00 00 40 81"))
    assert d == rplidar.Descriptor(length=5, mode=1, data_type=0x81)
    with pytest.raises(rplidar.ProtocolError):
        rplidar.parse_descriptor(bytes.fromhex("a5 00 05 00 00 40 81"))
    info = rplidar.parse_info(bytes((0x18, 29, 1, 7)) + bytes(range(16)))
    assert (info.model, info.firmware, info.hardware) == (0x18, "1.29", 7)
    assert info.serial_number == bytes(range(16)).hex().upper()
    assert rplidar.parse_health(bytes((2, 0x34, 0x12))) == rplidar.Health("error", 0x1234)
    with pytest.raises(rplidar.ProtocolError, match="status 3"):
        rplidar.parse_health(bytes((3, 0, 0)))


def test_a_node_decodes_as_the_protocol_lays_it_out():
    # quality 15, start: b0 = 15<<2 | 0<<1 | 1; angle 90.5 deg = q6 5792 = 0x16A0; 1234.5 mm = q2 4938
    q6, q2 = 5792, 4938
    raw = bytes((15 << 2 | 1, (q6 & 0x7F) << 1 | 1, q6 >> 7)) + struct.pack("<H", q2)
    node = rplidar.decode_node(raw)
    assert node == rplidar.Node(start=True, quality=15, angle_deg=90.5, distance_mm=1234.5)
    assert rplidar.encode_node(node) == raw


def test_the_parser_resyncs_after_garbage_and_counts_bad_nodes():
    nodes = [rplidar.Node(k == 0, 10, k * 2.0, 1000.0 + k) for k in range(20)]
    stream = b"".join(rplidar.encode_node(n) for n in nodes)
    parser = rplidar.NodeParser()
    out = parser.feed(b"\x00\x00" + stream[:7])  # joined mid-stream, a node split across reads
    out += parser.feed(stream[7:])
    assert [n.distance_mm for n in out] == [n.distance_mm for n in nodes]
    assert parser.bad_nodes == 2


def test_revolutions_split_at_the_start_flag_and_bin_counter_clockwise():
    asm = rplidar.RevolutionAssembler()
    partial = [rplidar.Node(False, 10, 350.0, 500.0)]
    turn = [rplidar.Node(k == 0, 10, k * 90.0, 1000.0 * (k + 1)) for k in range(4)]
    assert asm.add(partial + turn) == []  # the partial turn is dropped; the turn is not closed yet
    (rev,) = asm.add([rplidar.Node(True, 10, 0.0, 1.0)])
    assert rev.distances_mm.tolist() == [1000.0, 2000.0, 3000.0, 4000.0]
    ranges = rplidar.bin_revolution(rev, 4)
    # clockwise 90 deg is the robot's right (bearing -90 deg = beam 3)
    assert ranges.tolist() == [1.0, 4.0, 3.0, 2.0]
    # mounted with its mark pointing left (yaw 90 deg): clockwise 90 deg is then forward
    assert rplidar.bin_revolution(rev, 4, yaw_deg=90.0).tolist() == [2.0, 1.0, 4.0, 3.0]


# ------------------------------------------------------------------ against the pty emulator

SCENE = [circle_at(1.0, 0.0, 0.035), circle_at(1.5, 120.0, 0.035), circle_at(0.8, -100.0, 0.035)]


@pytest.fixture
def emulator():
    emu = RplidarEmulator(SCENE).start()
    yield emu
    emu.close()


@pytest.fixture
def reader_of():
    readers = []

    def _open(emu, **kwargs):
        reader = RplidarReader(emu.path, 115200, WallClock(), **kwargs).start()
        readers.append(reader)
        return reader

    yield _open
    for r in readers:
        r.close()


def test_the_reader_starts_the_device_and_delivers_revolutions(emulator, reader_of):
    reader = reader_of(emulator)
    assert reader.state() in (LINK_WAITING, LINK_OK)
    assert wait_until(lambda: reader.revolutions >= 3, CONDITION_BOUND_S), reader.failure
    assert emulator.requests[:4] == [rplidar.STOP, rplidar.GET_HEALTH, rplidar.GET_INFO, rplidar.SET_MOTOR_PWM]
    assert rplidar.SCAN in emulator.requests
    assert emulator.motor_pwm == rplidar.DEFAULT_MOTOR_PWM and emulator.bad_request_checksums == 0
    assert reader.health == rplidar.Health("good", 0)
    assert reader.info is not None and (reader.info.model, reader.info.firmware) == (0x28, "1.29")
    assert reader.state() == LINK_OK
    rev, _, period = reader.take()
    assert len(rev.distances_mm) == emulator.nodes
    np.testing.assert_allclose(rev.distances_mm, emulator.distances_mm())
    assert 0.0 < period < 1.0
    assert reader.bad_nodes == 0


def test_corrupted_nodes_are_dropped_and_the_stream_goes_on(emulator, reader_of):
    emulator.corrupt_every = 50
    reader = reader_of(emulator)
    assert wait_until(lambda: reader.revolutions >= 3, CONDITION_BOUND_S), reader.failure
    assert reader.bad_nodes > 0
    assert reader.state() == LINK_OK
    rev, _, _ = reader.take()
    assert emulator.nodes - 40 < len(rev.distances_mm) < emulator.nodes


def test_a_stalled_stream_is_a_lost_link(emulator, reader_of):
    reader = reader_of(emulator, scan_timeout_s=0.3)
    assert wait_until(lambda: reader.state() == LINK_OK, CONDITION_BOUND_S), reader.failure
    emulator.stalled = True
    assert wait_until(lambda: reader.state() == LINK_LOST, CONDITION_BOUND_S)
    assert reader.failure is None  # the port is still open: it just went quiet
    emulator.stalled = False
    assert wait_until(lambda: reader.state() == LINK_OK, CONDITION_BOUND_S)


def test_an_unplugged_lidar_is_a_lost_link(emulator, reader_of):
    reader = reader_of(emulator)
    assert wait_until(lambda: reader.state() == LINK_OK, CONDITION_BOUND_S), reader.failure
    emulator.unplug()
    assert wait_until(lambda: reader.state() == LINK_LOST, CONDITION_BOUND_S)
    assert reader.failure is not None and emulator.path in reader.failure


def test_a_device_that_never_answers_is_lost_not_waiting(tmp_path, reader_of):
    class Silent(RplidarEmulator):
        def _answer(self, cmd, payload):
            pass

    emu = Silent(SCENE).start()
    try:
        reader = reader_of(emu)
        assert wait_until(lambda: reader.state() == LINK_LOST, CONDITION_BOUND_S)
        assert "no descriptor" in (reader.failure or "")
    finally:
        emu.close()


# ------------------------------------------------------------------ through perception


def test_a_revolution_goes_through_perception_as_the_worlds_scan_does(reader_of):
    scenario = load_scenario(None)
    config = agent_config(scenario, 1)
    robots = {r.id: r for r in scenario.robots}
    me = robots[1]
    c, s = math.cos(me.heading_rad), math.sin(me.heading_rad)
    radius = scenario.world.body.sensor_radius_m
    circles, truth = [], []
    for j in config.neighbors:
        d = np.subtract(robots[j].position_m, me.position_m)
        body = (c * d[0] + s * d[1], -s * d[0] + c * d[1])  # world -> robot 1's body frame
        circles.append((body[0], body[1], radius))
        truth.append(math.hypot(*body))
    emu = RplidarEmulator(circles, nodes=1440).start()
    try:
        reader = reader_of(emu)
        assert wait_until(lambda: reader.revolutions >= 2, CONDITION_BOUND_S), reader.failure
        rev, _, period = reader.take()
    finally:
        emu.close()
    beams = scenario.world.lidar.beams
    ranges = rplidar.bin_revolution(rev, beams)
    from_device = LidarSweep(1, 0, 0.0, 2 * math.pi / beams, period, ranges)
    # the world's convention, computed here: beam b at b * 2 pi / beams, ray-cast to the circles
    angles = np.arange(beams) * 2 * math.pi / beams
    direct = np.full(beams, np.inf)
    for cx, cy, r in circles:
        direct = np.minimum(direct, ray_circles(0.0, 0.0, np.cos(angles), np.sin(angles), cx, cy, r))
    direct[np.isinf(direct)] = 0.0
    from_world = LidarSweep(1, 0, 0.0, 2 * math.pi / beams, period, direct.astype(np.float32))
    seen = []
    for sweep in (from_device, from_world):
        perception = Perception(config)
        perception.update(sweep, 0.0)
        obs = perception.observe(0.0)
        assert obs.measured.all(), obs
        seen.append(obs.rho)
    np.testing.assert_allclose(seen[0], truth, atol=0.01)
    np.testing.assert_allclose(seen[0], seen[1], atol=0.005)
