"""The motor line protocol by hand, the motor link against a pty microcontroller stand-in, and
the whole serial port under an agent: losing the LIDAR or the motor controller stops the robot
and shows in its telemetry."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.agents.agent import Agent
from phalanx.agents.clock import TickSchedule
from phalanx.agents.inputs import LINK_LOST, LINK_OK
from phalanx.agents.process import AgentProcess
from phalanx.clock import WallClock
from phalanx.devices import motor_link
from phalanx.runtime.serial_port import MotorLink, SerialPort
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.load import load_scenario
from phalanx.scenario.port import SerialPortSpec
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import Telemetry
from tests.devices.emulators import MotorEmulator, RplidarEmulator, circle_at
from tests.runtime.helpers import CONDITION_BOUND_S, wait_until


def test_lines_carry_the_nmea_checksum():
    # V,12,150,-30,0: XOR of its characters, computed here one by one
    body = "V,12,150,-30,0"
    x = 0
    for ch in body:
        x ^= ord(ch)
    assert motor_link.setpoint(12, 0.150, -0.030) == f"{body}*{x:02X}\n".encode()
    assert motor_link.parse(f"{body}*{x:02X}\n".encode()) == motor_link.Message("V", ("12", "150", "-30", "0"))
    assert motor_link.parse(f"{body}*{(x ^ 1):02X}".encode()) == "checksum"
    assert motor_link.parse(b"V,12,150*00") in ("checksum", "syntax")
    assert motor_link.parse(b"no star") == "syntax"
    with pytest.raises(ValueError, match="beyond"):
        motor_link.setpoint(1, 11.0, 0.0)


def test_the_link_state_follows_the_acknowledgements():
    link = motor_link.MotorLinkState(ack_timeout_s=0.5)
    assert link.state(0.0) == "waiting"
    link.sent(0, 0.0)
    link.received(motor_link.Message("A", ("0",)))
    assert link.state(0.1) == LINK_OK
    link.sent(1, 1.0)
    link.sent(2, 1.2)
    assert link.state(1.4) == LINK_OK
    assert link.state(1.6) == LINK_LOST  # seq 1 unanswered for 0.6 s
    link.received(motor_link.Message("A", ("2",)))  # 2 applied: 1 is superseded
    assert link.state(1.7) == LINK_OK
    link.received(motor_link.Message("F", ("watchdog",)))
    assert link.state(1.7) == LINK_LOST


@pytest.fixture
def controller():
    emu = MotorEmulator().start()
    yield emu
    emu.close()


def test_set_points_reach_the_controller_and_are_acknowledged(controller):
    link = MotorLink(controller.path, 115200, WallClock(), watchdog_ms=300).start()
    try:
        assert wait_until(lambda: controller.watchdog_ms == 300, CONDITION_BOUND_S)
        link.send(0.12, -0.05)
        assert wait_until(lambda: controller.setpoints and link.state() == LINK_OK, CONDITION_BOUND_S)
        assert controller.setpoints[-1][1:] == (120, -50, 0) and controller.wheels == (120, -50)
        assert controller.bad_lines == 0
        # no set-point for longer than the watchdog: the controller stops on its own and says so
        assert wait_until(lambda: controller.watchdog_stops == 1, CONDITION_BOUND_S)
        assert controller.wheels == (0, 0)
        assert wait_until(lambda: link.state() == LINK_LOST, CONDITION_BOUND_S)
        link.send(0.01, 0.0)  # a fresh set-point acknowledged clears the fault
        assert wait_until(lambda: link.state() == LINK_OK, CONDITION_BOUND_S)
    finally:
        link.close()
    assert controller.wheels == (0, 0)  # closing sends S


def test_a_controller_that_stops_answering_is_a_lost_link(controller):
    link = MotorLink(controller.path, 115200, WallClock(), watchdog_ms=200).start()
    try:
        link.send(0.0, 0.0)
        assert wait_until(lambda: link.state() == LINK_OK, CONDITION_BOUND_S)
        controller.muted = True
        link.send(0.05, 0.0)
        assert wait_until(lambda: link.state() == LINK_LOST, CONDITION_BOUND_S)
    finally:
        link.close()


def test_an_unplugged_controller_is_a_lost_link(controller):
    link = MotorLink(controller.path, 115200, WallClock(), watchdog_ms=200).start()
    try:
        link.send(0.0, 0.0)
        assert wait_until(lambda: link.state() == LINK_OK, CONDITION_BOUND_S)
        controller.unplug()
        assert wait_until(lambda: link.state() == LINK_LOST, CONDITION_BOUND_S)
    finally:
        link.close()


@pytest.mark.parametrize("lost", ["lidar", "motor"])
def test_losing_a_device_stops_the_robot_and_shows_in_telemetry(lost):
    scenario = load_scenario(None)
    config = agent_config(scenario, 1)
    # the neighbours where robot 1 expects them, so its law has something to say
    circles = [(x, y, scenario.world.body.sensor_radius_m) for x, y in config.guess_m]
    circles.append(circle_at(3.0, 180.0, 0.2))
    lidar, motor = RplidarEmulator(circles, nodes=1440).start(), MotorEmulator().start()
    clock = WallClock()
    spec = SerialPortSpec(lidar_device=lidar.path, motor_device=motor.path, motor_watchdog_ms=300, scan_timeout_s=0.4)
    port = SerialPort(spec, 1, clock)
    bus = InMemoryBus()
    telemetry: list[Telemetry] = []
    decoder = decoder_for_kind("telemetry", config.fleet)
    bus.subscribe(keys.telemetry(config.fleet, 1), lambda k, p: telemetry.append(decoder.decode(k, p)))
    schedule = TickSchedule(config.rate_hz, 0.0, 0.0, np.random.default_rng(0), start_s=clock.now())
    proc = AgentProcess(Agent(config), bus, clock, schedule, port=port)
    try:

        def tick_until(cond, timeout_s):
            def step():
                proc.tick_once(clock.now())
                return cond()

            return wait_until(step, timeout_s, interval_s=0.05)

        assert tick_until(
            lambda: telemetry[-1].links == {"lidar": "ok", "motor": "ok"} and proc.stats.scans > 0, CONDITION_BOUND_S
        )
        assert tick_until(lambda: motor.wheels != (0, 0), CONDITION_BOUND_S), "the robot never moved toward its shape"
        assert telemetry[-1].received.get("lidar", 0) > 0
        if lost == "lidar":
            lidar.unplug()
        else:
            motor.muted = True
        assert tick_until(lambda: telemetry[-1].links[lost] == LINK_LOST, CONDITION_BOUND_S)
        assert (telemetry[-1].vx, telemetry[-1].vy) == (0.0, 0.0)
        if lost == "lidar":  # the controller still hears the agent, and what it hears is a stop
            assert tick_until(lambda: motor.wheels == (0, 0), CONDITION_BOUND_S)
    finally:
        port.close()
        lidar.close()
        motor.close()
