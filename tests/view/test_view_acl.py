"""The view's identity on the wire, through a real router: it reads what it draws, and writes nothing.

Each denial sits beside a positive control (the same traffic reaches an allowed receiver).
"""

from __future__ import annotations

import time

import pytest

from phalanx.runtime.view import view_key_exprs
from phalanx.wire import keys
from tests.runtime.helpers import Collector, wait_delivering
from tests.runtime.test_acl import DENIAL_WAIT_S, _publish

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
        assert got.wait_for(5, key), (key, got.keys())  # every sample, not only the first


def test_view_cannot_read_commands_or_publish_anything(router, open_client):
    f = router.run_dir.fleet
    operator, agent1, view = open_client("operator"), open_client("agent-1"), open_client("view")
    at_view, at_agent1 = Collector(), Collector()
    view.declare_subscriber(keys.op(f, "*"), at_view)  # denied
    view.declare_subscriber(keys.cmd(f, "*"), at_view)  # denied
    agent1.declare_subscriber(keys.op(f, 1), at_agent1)
    assert wait_delivering(operator, keys.op(f, 1))
    _publish(operator, keys.op(f, 1), declared=True)
    _publish(agent1, keys.cmd(f, 1), declared=True)
    assert at_agent1.wait_for(5, keys.op(f, 1))  # positive control
    time.sleep(DENIAL_WAIT_S)
    assert at_view.keys() == []
    _publish(view, keys.op(f, 1), n=3)  # the view may not command a robot
    time.sleep(DENIAL_WAIT_S)
    assert at_agent1.count(keys.op(f, 1)) == 5  # the operator's five, none of the view's three
