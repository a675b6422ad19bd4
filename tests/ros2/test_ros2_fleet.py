"""Agents on the ROS 2 port through a real router: the ACL gives each agent exactly its robot's
ROS 2 keys (each denial beside a positive control), and ``phalanx up`` runs the paper's square
with the world serving the robots as ROS 2 nodes: it settles as on the Phalanx port, and a ROS 2
tool with the view's credentials sees the robots' nodes and reads their odometry."""

from __future__ import annotations

import json
import sys

import pytest
import zenoh

from phalanx.recording import read_recording
from phalanx.ros2 import messages as m
from phalanx.runtime import session as runtime_session
from phalanx.runtime.ros2_robots import ros2_keys
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from tests.runtime.helpers import REPO, Collector, KeyPacer, Process, free_port, wait_delivering, wait_until

pytestmark = pytest.mark.multiprocess

N = 3
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"


def _put(session, key: str, payload: bytes, n: int = N) -> None:
    """``n`` samples on ``key``, blocking rather than dropping under congestion (a loaded machine
    fills the queues), so "nothing arrived" can only mean "denied"."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    pace = KeyPacer()
    for _ in range(n):
        pace(key)
        pub.put(payload)


@pytest.fixture
def ros2_run(tmp_path, start_router):
    scenario = load_scenario(SCENARIO, ["port.kind=ros2"])
    ros2 = ros2_keys(scenario)
    run = runtime_session.create_run_dir(
        scenario.fleet,
        [r.id for r in scenario.robots],
        f"tcp/127.0.0.1:{free_port()}",
        path=tmp_path / "run",
        ros2=ros2,
    )
    start_router(run)
    sessions = []

    def open_as(user: str):
        s = runtime_session.open_session(run, user)
        sessions.append(s)
        return s

    yield run, ros2, open_as
    for s in reversed(sessions):
        s.close()


def test_an_agent_gets_its_robots_ros2_scan_and_nothing_else(ros2_run):
    run, ros2, open_as = ros2_run
    f = run.fleet
    world, agent1 = open_as("world"), open_as("agent-1")
    got = Collector()
    for key in (ros2[2].scan, keys.scan(f, 1), ros2[1].scan):  # its own last: the control's way in
        agent1.declare_subscriber(key, got)
    assert wait_delivering(world, ros2[1].scan)
    _put(world, ros2[2].scan, b"robot 2's")
    _put(world, keys.scan(f, 1), b"phalanx scan/1")
    _put(world, ros2[1].scan, b"own")  # the positive control, sent after the denied
    assert got.wait_for(N, ros2[1].scan), got.keys()
    assert set(got.keys()) == {ros2[1].scan}  # neither robot 2's ROS 2 scan nor the Phalanx scan/1


def test_an_agent_drives_its_own_robot_only(ros2_run):
    run, ros2, open_as = ros2_run
    f = run.fleet
    world, agent1 = open_as("world"), open_as("agent-1")
    got = Collector()
    for key in (ros2[2].cmd_vel, keys.cmd(f, 1), ros2[1].cmd_vel):
        world.declare_subscriber(key, got)
    assert wait_delivering(agent1, ros2[1].cmd_vel)
    twist = m.encode(m.twist(0.1, 0.0))
    _put(agent1, ros2[2].cmd_vel, twist)
    _put(agent1, keys.cmd(f, 1), b"phalanx cmd/1")
    _put(agent1, ros2[1].cmd_vel, twist)  # the positive control, sent after the denied
    assert got.wait_for(N, ros2[1].cmd_vel), got.keys()
    assert set(got.keys()) == {ros2[1].cmd_vel}


def test_an_agent_declares_its_own_nodes_tokens_only(ros2_run):
    run, ros2, open_as = ros2_run
    agent1, view = open_as("agent-1"), open_as("view")
    own, own_later = (ros2[1].agent_tokens.replace("*/*/*/*", f"z/0/{n}/NN").removesuffix("/**") for n in (0, 1))
    other = ros2[2].agent_tokens.replace("*/*/*/*", "z/0/0/NN").removesuffix("/**")
    seen = Collector()
    view.liveliness().declare_subscriber("@ros2_lv/0/**", seen, history=True)
    # one of its own tokens first, until the view sees it (as history if the view's subscription
    # reaches the router later): from then on the view's subscription is in place
    tokens = [agent1.liveliness().declare_token(own)]
    assert seen.wait_for(1, own), seen.keys()
    tokens.append(agent1.liveliness().declare_token(other))  # denied: robot 2's agent node
    tokens.append(agent1.liveliness().declare_token(own_later))  # the control, declared after it
    assert seen.wait_for(1, own_later), seen.keys()
    assert set(seen.keys()) == {own, own_later}


def test_the_paper_square_settles_with_agents_on_the_ros2_port_and_ros2_tools_see_the_robots(tmp_path):
    record = tmp_path / "run.mcap"
    argv = [sys.executable, "-m", "phalanx", "up", str(SCENARIO), "--set", "port.kind=ros2", "--duration", "25"]
    argv += ["--port", str(free_port()), "--run-dir", str(tmp_path / "run"), "--record", str(record), "--no-scans"]
    up = Process(argv, tmp_path / "up.log")
    try:
        assert up.wait_for_log("alive=8/8", 60.0), up.log_text()[-3000:]
        run = runtime_session.load_run_dir(tmp_path / "run")
        assert sorted(run.ros2) == [1, 2, 3, 4]
        view = runtime_session.open_session(run, "view")
        try:
            odoms: list[bytes] = []
            view.declare_subscriber(run.ros2[3].odom, lambda s: odoms.append(s.payload.to_bytes()))
            assert wait_until(lambda: len(odoms) >= 2, 30.0), "no odometry reached a ROS 2 tool"
            odom = m.decode(odoms[-1], m.ODOMETRY)
            assert odom.child_frame_id == "robot3/base_link" and odom.header.frame_id == "world"
            nodes: set[str] = set()

            def graph_seen() -> bool:
                for reply in view.liveliness().get("@ros2_lv/0/**", timeout=5.0):
                    if reply.ok is not None and "/NN/" in str(reply.ok.key_expr):
                        nodes.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
                return len(nodes) >= 9

            assert wait_until(graph_seen, 30.0, 0.5), nodes
            assert nodes == {
                *(f"phalanx_agent_{k}" for k in range(1, 5)),
                *(f"phalanx_robot_{k}" for k in range(1, 5)),
                "phalanx_world",
            }
        finally:
            view.close()
        assert wait_until(lambda: up.popen.poll() is not None, 25.0 + 45.0, 0.2), up.log_text()[-3000:]
    finally:
        up.stop()
    log = up.log_text()
    assert up.popen.returncode == 0 and "verdict healthy" in log, log[-3000:]
    report = json.loads(record.with_suffix(".report.json").read_text())
    assert (
        report["final_shape_error_m"] < 0.02
    )  # the bound the Phalanx port's run is held to (tests/runtime/test_up.py)
    rec = read_recording(record)
    for robot in (1, 2, 3, 4):  # every agent's scans came over ROS 2: counted under its topic, none on scan/K
        received = rec.telemetry[robot].received
        assert received[f"/robot{robot}/scan"][-1] > 10 and f"scan/{robot}" not in received
    assert "port=ros2" in (tmp_path / "run" / "logs" / "agent-1.log").read_text()
