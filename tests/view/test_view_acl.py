"""The view's identity on the wire, through a real router: it reads what it draws, and writes nothing.

Each denial sits beside a positive control (the same traffic reaches an allowed receiver), and
is followed by allowed traffic on the same way that arrives (no sleep to see that nothing comes).
"""

from __future__ import annotations

import pytest

from phalanx.runtime.view import view_key_exprs
from phalanx.wire import keys
from tests.runtime.helpers import Collector, control_arrives, wait_delivering
from tests.runtime.test_acl import N, _publish

pytestmark = pytest.mark.multiprocess


def test_view_receives_truth_meta_telemetry_and_scans_from_declared_publishers(router, open_client):
    f = router.run_dir.fleet
    world, agent2, view = open_client("world"), open_client("agent-2"), open_client("view")
    got = Collector()
    for _, key in view_key_exprs(f, scans=True):
        view.declare_subscriber(key, got)
    sent = [keys.truth(f), keys.world_meta(f), keys.scan(f, 3)]
    assert wait_delivering(world, *sent) and wait_delivering(agent2, keys.telemetry(f, 2))
    for key in sent:
        _publish(world, key, declared=True)
    _publish(agent2, keys.telemetry(f, 2), declared=True)
    for key in [*sent, keys.telemetry(f, 2)]:
        assert got.wait_for(N, key), (key, got.keys())  # every sample, not only the first


def test_view_cannot_read_commands_or_publish_anything(router, open_client):
    f = router.run_dir.fleet
    operator, agent1, view = open_client("operator"), open_client("agent-1"), open_client("view")
    world = open_client("world")
    at_view, at_agent1 = Collector(), Collector()
    view.declare_subscriber(keys.op(f, "*"), at_view)  # denied
    view.declare_subscriber(keys.cmd(f, "*"), at_view)  # denied
    view.declare_subscriber(keys.telemetry(f, 1), at_view)  # allowed: the control's way in, declared last
    agent1.declare_subscriber(keys.op(f, 1), at_agent1)
    assert wait_delivering(operator, keys.op(f, 1)) and wait_delivering(agent1, keys.telemetry(f, 1))
    _publish(operator, keys.op(f, 1), declared=True)
    _publish(agent1, keys.cmd(f, 1), declared=True)
    assert at_agent1.wait_for(N, keys.op(f, 1))  # positive control: the operator's commands went out
    # Agent 1's telemetry, sent after its commands, reaches the view: they would have too. The
    # operator may send the view nothing: its commands reaching agent 1 (above) mean the router
    # has handled them; agent 1's telemetry, sent after that, reaches the view behind anything
    # the router forwarded to it before.
    assert control_arrives(agent1, keys.telemetry(f, 1), at_view)
    assert set(at_view.keys()) == {keys.telemetry(f, 1)}
    _publish(view, keys.op(f, 1), n=3)  # the view may not command a robot
    # The view may put nothing, so its own way holds no control. It declares a subscription
    # after its puts: the router handles the two in order, so once the world is told of that
    # subscription, the puts were handled (forwarded, had they been allowed); the operator's
    # command to robot 1, sent after that, reaches agent 1 behind whatever was forwarded then.
    view.declare_subscriber(keys.scan(f, 3), Collector())
    assert wait_delivering(world, keys.scan(f, 3)), "the view's subscription never reached the world"
    assert control_arrives(operator, keys.op(f, 1), at_agent1)
    assert at_agent1.count(keys.op(f, 1)) == N + 1  # the operator's N and its control, none of the view's three
