"""One loop, two hosts: the same malformed samples, fed to the same loop objects on the
simulator's in-memory bus and over a real Zenoh router, are dropped for the same reasons.

The world server gets them on ``cmd/1`` (sent as agent 1), robot 1's agent on ``scan/1`` (sent as
the world) and ``op/1`` (sent as the operator): each sender is the one the ACL lets publish there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phalanx.agents.process import AgentProcess
from phalanx.build import build_agent, build_world
from phalanx.clock import SimClock, SimTimebase, WallClock
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.world.loop import WorldServer
from tests.runtime.helpers import CONDITION_BOUND_S, wait_delivering, wait_until
from tests.runtime.test_wire_flood import bad_payloads

pytestmark = pytest.mark.multiprocess

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


class Counting:
    """A transport that counts the samples it has delivered to its loop."""

    def __init__(self, inner):
        self.inner = inner
        self.delivered = 0

    def publish(self, key, payload):
        self.inner.publish(key, payload)

    def subscribe(self, key_expr, handler):
        def counted(key, payload):
            handler(key, payload)
            self.delivered += 1

        self.inner.subscribe(key_expr, counted)


def feed(samples, transport: Counting, send, after_each) -> None:
    """Send each sample, wait (bounded) until the loop has it, then let the loop act on it."""
    for payload in samples:
        before = transport.delivered
        send(payload)
        assert wait_until(lambda before=before: transport.delivered > before, CONDITION_BOUND_S), (
            "a sample never arrived"
        )
        after_each()


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


def samples_for(scenario, kind):
    payloads = bad_payloads(scenario.fleet, kind, 1, np.random.default_rng(5))
    return [p for p in payloads if len(p) < (1 << 20) + 100]  # the oversize one is covered by the codec tests


def world_drops(server: WorldServer) -> dict:
    return {"decoder": dict(server.decoder.stats.counts), "total": server.dropped}


def agent_drops(proc: AgentProcess) -> dict:
    return {"decoder": dict(proc.drops.counts), "total": proc.stats.dropped, "telemetry": proc.agent.dropped}


def test_the_world_server_drops_the_same_samples_for_the_same_reasons_in_both_modes(
    scenario, make_run_dir, start_router, open_client
):
    samples = samples_for(scenario, "cmd")
    key = keys.cmd(scenario.fleet, 1)

    bus = Counting(InMemoryBus())
    sim = build_world(scenario, bus, SimClock(SimTimebase()))
    feed(samples, bus, lambda p: bus.publish(key, p), lambda: sim.step(sim.world.time))

    run = make_run_dir(fleet=scenario.fleet, robots=(1, 2, 3, 4))
    start_router(run)
    zenoh_in = Counting(ZenohTransport(open_client("world", run)))
    real = build_world(scenario, zenoh_in, WallClock())
    sender_session = open_client("agent-1", run)
    sender = ZenohTransport(sender_session)
    assert wait_delivering(sender_session, key), "the world's subscription never reached the sender"
    feed(samples, zenoh_in, lambda p: sender.publish(key, p), lambda: real.step(real.world.time))

    assert world_drops(real) == world_drops(sim)
    assert world_drops(sim)["total"] >= 8


def test_the_agent_drops_the_same_samples_for_the_same_reasons_in_both_modes(
    scenario, make_run_dir, start_router, open_client
):
    config = agent_config(scenario, 1)
    scan_key, op_key = keys.scan(scenario.fleet, 1), keys.op(scenario.fleet, 1)
    scans, ops = samples_for(scenario, "scan"), samples_for(scenario, "op")

    def make(transport, clock):
        return build_agent(config, transport, clock)

    bus = Counting(InMemoryBus())
    sim = make(bus, SimClock(SimTimebase()))
    feed(scans, bus, lambda p: bus.publish(scan_key, p), sim.wake)
    feed(ops, bus, lambda p: bus.publish(op_key, p), sim.wake)

    run = make_run_dir(fleet=scenario.fleet, robots=(1, 2, 3, 4))
    start_router(run)
    zenoh_in = Counting(ZenohTransport(open_client("agent-1", run)))
    real = make(zenoh_in, WallClock())
    world_session, operator_session = open_client("world", run), open_client("operator", run)
    world, operator = ZenohTransport(world_session), ZenohTransport(operator_session)
    assert wait_delivering(world_session, scan_key) and wait_delivering(operator_session, op_key), (
        "the agent's subscriptions never reached the senders"
    )
    feed(scans, zenoh_in, lambda p: world.publish(scan_key, p), real.wake)
    feed(ops, zenoh_in, lambda p: operator.publish(op_key, p), real.wake)

    assert agent_drops(real) == agent_drops(sim)
    assert agent_drops(sim)["total"] >= 10
