"""The router's ACL, through a real router subprocess and real client sessions on loopback.

Each denial is checked next to a positive control in the same test: the allowed receiver
does get the traffic, so "nothing arrived" means "denied", not "nothing was sent". And the
denied traffic is followed, from the same sender to the same receiving session, by a sample
that is allowed (:func:`tests.runtime.helpers.control_arrives`): once that has arrived, what was
sent before it would have arrived too, so no test sleeps to see that nothing comes.
"""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from phalanx import roles
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import (
    Collector,
    KeyPacer,
    control_arrives,
    wait_delivering,
)

pytestmark = pytest.mark.multiprocess

N = 3


def _publish(session, key: str, n: int = N, declared: bool = False) -> None:
    """``n`` samples on ``key``; they block rather than drop under congestion (a loaded machine
    fills the queues), so "nothing arrived" can only mean "denied"."""
    block = zenoh.CongestionControl.BLOCK
    pub = session.declare_publisher(key, congestion_control=block) if declared else None
    pace = KeyPacer()
    for i in range(n):
        pace(key)
        (pub.put if pub else lambda p: session.put(key, p, congestion_control=block))(f"{key}#{i}".encode())


def test_agent_cannot_receive_another_agents_scan_or_operator_command(router, open_client):
    f = router.run_dir.fleet
    world, operator = open_client("world"), open_client("operator")
    agent1, agent2 = open_client("agent-1"), open_client("agent-2")
    got1, got2 = Collector(), Collector()
    for key in (keys.scan(f, 1), keys.op(f, 1)):
        agent1.declare_subscriber(key, got1)
        agent2.declare_subscriber(key, got2)  # denied: not agent 2's keys
    for key in (keys.scan(f, 2), keys.op(f, 2)):  # its own: the controls' way in
        agent2.declare_subscriber(key, got2)
    assert wait_delivering(world, keys.scan(f, 1), keys.scan(f, 2))
    assert wait_delivering(operator, keys.op(f, 1), keys.op(f, 2))
    _publish(world, keys.scan(f, 1), declared=True)
    _publish(operator, keys.op(f, 1))

    assert got1.wait_for(N, keys.scan(f, 1)) and got1.wait_for(N, keys.op(f, 1)), got1.keys()
    assert control_arrives(world, keys.scan(f, 2), got2) and control_arrives(operator, keys.op(f, 2), got2)
    assert set(got2.keys()) == {keys.scan(f, 2), keys.op(f, 2)}  # the controls only


def test_agent_cannot_subscribe_a_wildcard_of_other_robots(router, open_client):
    """``scan/*`` is denied (a rule on ``scan/2`` does not allow it), so robots 1 and 3's scans
    never reach agent 2; its own key works, and with its own subscription in place ``scan/*``
    sees only its own key (the session dispatches what the router delivered to it, and that is
    ``scan/2`` only). Robot 2's scans, sent after the others, are the control."""
    f = router.run_dir.fleet
    world, agent2 = open_client("world"), open_client("agent-2")
    own, star = Collector(), Collector()
    agent2.declare_subscriber(keys.scan(f, "*"), star)  # denied
    agent2.declare_subscriber(keys.scan(f, 2), own)
    assert wait_delivering(world, keys.scan(f, 2))
    for robot in (1, 3, 2):
        _publish(world, keys.scan(f, robot), n=2)
    assert own.wait_for(2, keys.scan(f, 2)) and control_arrives(world, keys.scan(f, 2), own)
    assert set(star.keys()) == {keys.scan(f, 2)}
    assert set(own.keys()) == {keys.scan(f, 2)}


def test_agent_cannot_move_another_robot(router, open_client):
    f = router.run_dir.fleet
    world, recorder = open_client("world"), open_client("recorder")
    agent1, agent2 = open_client("agent-1"), open_client("agent-2")
    at_world, at_recorder = Collector(), Collector()
    world.declare_subscriber(keys.cmd(f, "*"), at_world)
    for key in roles.RECORDER.read_exprs(f):
        recorder.declare_subscriber(key, at_recorder)
    assert wait_delivering(agent1, keys.cmd(f, 1)) and wait_delivering(agent2, keys.cmd(f, 2))
    _publish(agent2, keys.cmd(f, 1))  # forged: agent 2 on robot 1's key
    _publish(agent2, keys.cmd(f, 1), declared=True)
    _publish(agent2, keys.scan(f, 1))  # agents cannot publish scans either
    _publish(agent1, keys.cmd(f, 1))  # positive control

    assert at_world.wait_for(N, keys.cmd(f, 1))
    # agent 2's own command, after the forged ones, reaches the world and the recorder
    assert control_arrives(agent2, keys.cmd(f, 2), at_world) and control_arrives(agent2, keys.cmd(f, 2), at_recorder)
    assert at_world.count(keys.cmd(f, 1)) == N
    assert all(p.startswith(keys.cmd(f, 1).encode()) for k, p in at_world.samples if k == keys.cmd(f, 1))
    assert at_recorder.count(keys.cmd(f, 1)) == N
    assert at_recorder.count(keys.scan(f, 1)) == 0


@pytest.mark.parametrize("declared", [False, True], ids=["session_put", "declared_publisher"])
def test_agent_publishes_its_own_command_and_telemetry(router, open_client, declared):
    f = router.run_dir.fleet
    world, recorder, agent3 = open_client("world"), open_client("recorder"), open_client("agent-3")
    at_world, at_recorder = Collector(), Collector()
    world.declare_subscriber(keys.cmd(f, "*"), at_world)
    for key in roles.RECORDER.read_exprs(f):
        recorder.declare_subscriber(key, at_recorder)
    assert wait_delivering(agent3, keys.cmd(f, 3), keys.telemetry(f, 3))
    _publish(agent3, keys.cmd(f, 3), declared=declared)
    _publish(agent3, keys.telemetry(f, 3), declared=declared)

    assert at_world.wait_for(N, keys.cmd(f, 3))
    assert at_recorder.wait_for(N, keys.cmd(f, 3)) and at_recorder.wait_for(N, keys.telemetry(f, 3))
    assert control_arrives(agent3, keys.cmd(f, 3), at_world)  # sent after the telemetry
    assert at_world.count() == N + 1  # the world never sees telemetry


def test_recorder_sees_the_whole_fleet_and_publishes_nothing(router, open_client):
    f = router.run_dir.fleet
    world, operator, agent1 = open_client("world"), open_client("operator"), open_client("agent-1")
    recorder = open_client("recorder")
    at_recorder, at_agent1 = Collector(), Collector()
    # every kind the recorder reads, but of the scans only robot 2's: robot 3's is kept for the
    # ordered control below
    for key in roles.RECORDER.read_exprs(f):
        if key != keys.scan(f, "*"):
            recorder.declare_subscriber(key, at_recorder)
    recorder.declare_subscriber(keys.scan(f, 2), at_recorder)
    agent1.declare_subscriber(keys.op(f, 1), at_agent1)
    sent = [keys.scan(f, 2), keys.truth(f), keys.world_meta(f)]
    assert wait_delivering(world, *sent) and wait_delivering(operator, keys.op(f, 3), keys.op(f, 1))
    assert wait_delivering(agent1, keys.telemetry(f, 1))
    for key in sent:
        _publish(world, key, n=2, declared=True)
    _publish(operator, keys.op(f, 3), n=2, declared=True)
    _publish(agent1, keys.telemetry(f, 1), n=2, declared=True)
    _publish(recorder, keys.op(f, 1), n=2)  # the recorder may not publish

    for key in [*sent, keys.op(f, 3), keys.telemetry(f, 1)]:
        assert at_recorder.wait_for(2, key), (key, at_recorder.keys())
    # The recorder may put nothing, so its own way holds no control. It declares a subscription
    # after its puts: the router handles the two in order, so once the world is told of that
    # subscription, the puts were handled (forwarded, had they been allowed); the operator's
    # command to robot 1, sent after that, reaches agent 1 behind whatever was forwarded then.
    recorder.declare_subscriber(keys.scan(f, 3), Collector())
    assert wait_delivering(world, keys.scan(f, 3)), "the recorder's subscription never reached the world"
    assert control_arrives(operator, keys.op(f, 1), at_agent1)
    assert len(at_agent1.keys()) == 1  # the control only


def test_wrong_password_is_refused_at_once(router):
    creds = router.run_dir.credentials("agent-1")
    forged = runtime_session.Credentials(creds.user, creds.password + "x", creds.fleet, creds.endpoint)
    conf = zenoh.Config.from_json5(json.dumps(runtime_session.client_config_dict(forged)))
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    assert time.monotonic() - t0 < 2.0
    # Another user's password is no better than a wrong one.
    other = runtime_session.Credentials("agent-1", router.run_dir.password("agent-2"), creds.fleet, creds.endpoint)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(runtime_session.client_config_dict(other))))
    with runtime_session.open_client(creds.path):
        pass  # the right one works


def test_operator_hears_telemetry_and_the_fleet_shape_but_never_truth(router, open_client):
    """The operator confirms commands from telemetry and learns the fleet from world/shape; it
    may not subscribe world/meta (the resolved scenario, biases included) or truth. The recorder,
    subscribed to the same keys, is the positive control: everything was sent."""
    f = router.run_dir.fleet
    world, agent2, operator = open_client("world"), open_client("agent-2"), open_client("operator")
    recorder = open_client("recorder")
    at_operator, at_recorder = Collector(), Collector()
    for key in (keys.telemetry(f, "*"), keys.world_shape(f), keys.world_meta(f), keys.truth(f)):
        operator.declare_subscriber(key, at_operator)  # the last two are denied
    for key in roles.RECORDER.read_exprs(f):
        recorder.declare_subscriber(key, at_recorder)
    assert wait_delivering(world, keys.world_shape(f), keys.world_meta(f), keys.truth(f))
    assert wait_delivering(agent2, keys.telemetry(f, 2)) and wait_delivering(operator, keys.op(f, 1))
    for key in (keys.world_shape(f), keys.world_meta(f), keys.truth(f)):
        _publish(world, key, n=2, declared=True)
    _publish(agent2, keys.telemetry(f, 2), n=2, declared=True)
    _publish(operator, keys.world_shape(f), n=2)  # the operator may not forge the fleet's shape

    assert at_operator.wait_for(2, keys.telemetry(f, 2)) and at_operator.wait_for(2, keys.world_shape(f))
    for key in (keys.world_meta(f), keys.truth(f), keys.world_shape(f)):
        assert at_recorder.wait_for(2, key), (key, at_recorder.keys())
    # the world's shape, put after its meta and truth, reaches the operator: they would have too
    assert control_arrives(world, keys.world_shape(f), at_operator)
    assert at_operator.count(keys.world_meta(f)) == 0 and at_operator.count(keys.truth(f)) == 0
    # the operator's own command, put after its forged shape, reaches the recorder: the shape would have
    assert control_arrives(operator, keys.op(f, 1), at_recorder)
    assert at_recorder.count(keys.world_shape(f)) == 2 + 1  # the world's two and the control, not the operator's
    assert all(p.startswith(keys.world_shape(f).encode()) for k, p in at_operator.samples if k == keys.world_shape(f))


def test_an_agent_may_not_hear_other_robots_telemetry_or_the_fleet_shape(router, open_client):
    f = router.run_dir.fleet
    world, agent1, agent2 = open_client("world"), open_client("agent-1"), open_client("agent-2")
    operator = open_client("operator")
    at_agent1, at_operator = Collector(), Collector()
    for key in (keys.telemetry(f, "*"), keys.telemetry(f, 2), keys.world_shape(f)):
        agent1.declare_subscriber(key, at_agent1)  # all denied
    agent1.declare_subscriber(keys.scan(f, 1), at_agent1)  # its own: the control's way in, declared last
    operator.declare_subscriber(keys.telemetry(f, "*"), at_operator)
    operator.declare_subscriber(keys.world_shape(f), at_operator)
    assert wait_delivering(agent2, keys.telemetry(f, 2)) and wait_delivering(
        world, keys.world_shape(f), keys.scan(f, 1)
    )
    _publish(agent2, keys.telemetry(f, 2), n=2, declared=True)
    _publish(world, keys.world_shape(f), n=2, declared=True)
    assert at_operator.wait_for(2, keys.telemetry(f, 2)) and at_operator.wait_for(2, keys.world_shape(f))
    # Agent 2 may send agent 1 nothing, so the controls are chained: agent 2's next telemetry
    # reaching the operator means the router has handled (and forwarded, where allowed) the
    # telemetry before it; robot 1's scan, put by the world after that and after the shape,
    # then reaches agent 1 behind anything the router forwarded to it before.
    assert control_arrives(agent2, keys.telemetry(f, 2), at_operator)
    assert control_arrives(world, keys.scan(f, 1), at_agent1)
    assert at_agent1.keys() == [keys.scan(f, 1)]  # the control only
