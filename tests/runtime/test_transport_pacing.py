"""A burst of puts on one key reaches its subscriber whole through the router's per-key rate
limit: the transport paces them instead of letting the router drop the newest (a teleop's stop
right after its last key was lost that way, and the robots kept the key's command)."""

from __future__ import annotations

import pytest

from phalanx.runtime.transport import ZenohTransport
from phalanx.wire import keys
from tests.runtime.helpers import Collector, control_arrives, wait_delivering

pytestmark = pytest.mark.multiprocess

BURST = 20


@pytest.mark.parametrize("paced", [True, False])
def test_a_burst_on_one_key_arrives_whole_and_its_last_put_last(router, open_client, paced):
    f = router.run_dir.fleet
    operator, agent1 = open_client("operator"), open_client("agent-1")
    got = Collector()
    agent1.declare_subscriber(keys.op(f, 1), got)
    assert wait_delivering(operator, keys.op(f, 1))
    with ZenohTransport(operator, min_put_interval_s=None if paced else 0.0) as transport:
        for k in range(BURST):
            transport.publish(keys.op(f, 1), b"%d" % k)
        if paced:
            assert got.wait_for(BURST), got.count()
            assert [p for _, p in got.samples] == [b"%d" % k for k in range(BURST)]
        else:  # the control: unpaced, the router's limit drops most of the burst
            assert got.wait_for(1)
            # a put after the burst (paced) has arrived, so whatever the router let through has too
            assert control_arrives(operator, keys.op(f, 1), got)
            assert got.count() - 1 < BURST, "the router's rate limit dropped nothing: nothing is tested"
