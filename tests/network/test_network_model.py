"""The network model: each property against an independent count, on simulated time."""

from __future__ import annotations

import hashlib
import math

import msgspec
import numpy as np
import pytest

from phalanx.clock import SimClock, SimTimebase
from phalanx.loop import run_loops
from phalanx.network.model import NetworkTransport, delay_sampler, with_network
from phalanx.scenario.load import load_scenario
from phalanx.scenario.network import ChannelSpec, NetworkSpec
from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep
from phalanx.wire import keys
from phalanx.wire.codec import any_decoder, encode
from phalanx.wire.messages import Telemetry

FLEET = "t"


class Arrivals:
    """Every sample the inner bus delivers: (time [s], key, payload)."""

    def __init__(self, bus: InMemoryBus, timebase: SimTimebase):
        self.items: list[tuple[float, str, bytes]] = []
        bus.subscribe("**", lambda k, p: self.items.append((timebase.now(), k, p)))


class Sender:
    """A loop that publishes message ``i`` (its payload the index) on ``key`` every ``period`` [s]."""

    priority = 0
    reactive = False

    def __init__(self, transport, clock, key: str, period: float, count: int):
        self.transport, self.clock, self.key, self.period, self.count = transport, clock, key, period, count
        self.sent = 0

    def next_wake(self) -> float:
        return self.sent * self.period if self.sent < self.count else math.inf

    def wake(self) -> None:
        self.transport.publish(self.key, self.sent.to_bytes(4, "little"))
        self.sent += 1


def simulate(channel: ChannelSpec, count: int = 2000, period: float = 0.2, kind: str = "scan", seed: int = 3):
    """``count`` messages on one key of channel ``kind`` through the model; what arrived when."""
    timebase = SimTimebase()
    bus = InMemoryBus()
    arrivals = Arrivals(bus, timebase)
    name = {"scan": "scan", "cmd": "command", "op": "operator", "telemetry": "telemetry"}[kind]
    spec = NetworkSpec(**{name: channel})
    net = NetworkTransport(bus, spec, SimClock(timebase), seed)
    key = getattr(keys, kind)(FLEET, 1)
    sender = Sender(net, SimClock(timebase), key, period, count)
    run_loops([net, sender], timebase)
    sent_at = {i: i * period for i in range(count)}
    got = [(t, int.from_bytes(p, "little")) for t, _, p in arrivals.items]
    return net, sent_at, got


def test_a_constant_delay_delivers_every_message_that_much_later_in_order():
    net, sent_at, got = simulate(ChannelSpec(delay_s=0.35), count=200)
    assert [i for _, i in got] == list(range(200))
    assert np.allclose([t - sent_at[i] for t, i in got], 0.35)
    assert net.pending == 0


@pytest.mark.parametrize(
    "dist, mean, spread",
    [("uniform", 0.1, 0.05), ("normal", 0.2, 0.03), ("lognormal", 0.1, 0.08)],
)
def test_delay_distributions_have_the_mean_and_spread_asked(dist, mean, spread):
    sample = delay_sampler(ChannelSpec(delay=dist, delay_s=mean, delay_spread_s=spread))
    draws = np.array([sample(u) for u in np.random.default_rng(0).random(40000)])
    assert draws.min() >= 0
    assert draws.mean() == pytest.approx(mean, rel=0.02)
    expected_std = spread / math.sqrt(3) if dist == "uniform" else spread
    assert draws.std() == pytest.approx(expected_std, rel=0.05)


def test_random_delays_keep_the_links_order_unless_reordered():
    _, _, got = simulate(ChannelSpec(delay="uniform", delay_s=0.3, delay_spread_s=0.3), count=500, period=0.05)
    order = [i for _, i in got]
    assert order == sorted(order) and len(order) == 500
    _, sent_at, got = simulate(ChannelSpec(reorder=0.2, reorder_delay_s=0.15), count=2000, period=0.05)
    order = [i for _, i in got]
    held = [i for t, i in got if t - sent_at[i] > 0.1]
    assert sorted(order) == list(range(2000))
    assert order != sorted(order)
    assert len(held) / 2000 == pytest.approx(0.2, abs=0.03)


def test_independent_loss_drops_its_fraction():
    net, _, got = simulate(ChannelSpec(loss=0.3), count=5000)
    lost = 1 - len(got) / 5000
    assert abs(lost - 0.3) < 4 * math.sqrt(0.3 * 0.7 / 5000)
    assert net.stats["scan"].lost == 5000 - len(got)


def test_gilbert_elliott_bursts_have_the_markov_chains_length_and_rate():
    enter, leave = 0.05, 0.25
    _, _, got = simulate(ChannelSpec(burst_enter=enter, burst_exit=leave), count=20000)
    received = np.zeros(20000, bool)
    received[[i for _, i in got]] = True
    # the chain's stationary share of bad messages, and a burst's mean length 1 / burst_exit
    assert 1 - received.mean() == pytest.approx(enter / (enter + leave), rel=0.1)
    edges = np.diff(np.concatenate([[1], received.astype(int), [1]]))
    runs = np.flatnonzero(edges == 1) - np.flatnonzero(edges == -1)
    assert runs.mean() == pytest.approx(1 / leave, rel=0.1)


def test_duplicates_arrive_right_after_their_original():
    _, _, got = simulate(ChannelSpec(duplicate=0.25, delay_s=0.1), count=4000)
    indices = [i for _, i in got]
    doubled = len(indices) - len(set(indices))
    assert doubled / 4000 == pytest.approx(0.25, abs=0.03)
    assert indices == sorted(indices)


def test_a_key_is_a_link_of_its_own_seeded_by_seed_and_key():
    def fates(extra_key: bool, seed: int = 3) -> list[int]:
        timebase = SimTimebase()
        bus = InMemoryBus()
        arrivals = Arrivals(bus, timebase)
        net = NetworkTransport(bus, NetworkSpec(scan=ChannelSpec(loss=0.5)), SimClock(timebase), seed)
        for i in range(300):
            net.publish(keys.scan(FLEET, 1), i.to_bytes(4, "little"))
            if extra_key:
                net.publish(keys.scan(FLEET, 2), b"x")
        return [int.from_bytes(p, "little") for _, k, p in arrivals.items if k == keys.scan(FLEET, 1)]

    assert fates(False) == fates(True)  # traffic on scan/2 does not change scan/1's fate
    assert fates(False) == fates(False)
    assert fates(False) != fates(False, seed=4)


def test_truth_and_world_meta_are_never_touched():
    timebase = SimTimebase()
    bus = InMemoryBus()
    arrivals = Arrivals(bus, timebase)
    channel = ChannelSpec(loss=0.9, delay_s=1.0)
    spec = NetworkSpec(scan=channel, command=channel, operator=channel, telemetry=channel)
    net = NetworkTransport(bus, spec, SimClock(timebase), 1)
    for _ in range(50):
        net.publish(keys.truth(FLEET), b"t")
        net.publish(keys.world_meta(FLEET), b"m")
    assert len(arrivals.items) == 100 and net.pending == 0


def test_each_channel_models_its_own_key_kind():
    for kind in ("scan", "cmd", "op", "telemetry"):
        net, _, got = simulate(ChannelSpec(loss=0.5), count=400, kind=kind)
        assert 120 < len(got) < 280, kind


# ---------------------------------------------------------------- in the simulator


def _payload_digest(overrides: list[str], duration: float = 12.0) -> tuple[str, dict[str, int]]:
    """A hash of every sample the bus carried (key and bytes, in order), world/meta aside
    (its scenario text names the section), and the count per key. A telemetry's compute time
    is the host's wall time spent on the tick, so it is zeroed before hashing."""
    scn = load_scenario(None, ['sensor="ideal"', *overrides])
    decoder = any_decoder(scn.fleet)
    digest = hashlib.sha256()
    counts: dict[str, int] = {}
    original = InMemoryBus.publish

    def tap(self, key, payload):
        if not key.endswith("world/meta"):
            msg = decoder.decode(key, payload)
            if isinstance(msg, Telemetry):
                payload = encode(msgspec.structs.replace(msg, compute_time=0.0))
            digest.update(key.encode() + b"\0" + payload)
            counts[key] = counts.get(key, 0) + 1
        original(self, key, payload)

    InMemoryBus.publish = tap  # type: ignore[method-assign]
    try:
        run_lockstep(scn, duration)
    finally:
        InMemoryBus.publish = original  # type: ignore[method-assign]
    return digest.hexdigest(), counts


def test_an_all_zero_section_changes_no_published_byte():
    zero = [f"network.{c}.delay_s=0.0" for c in ("scan", "command", "operator", "telemetry")]
    assert load_scenario(None, zero).network is not None
    assert _payload_digest([]) == _payload_digest(zero)


def test_without_the_section_the_recorded_scenario_does_not_name_it():
    from phalanx.scenario.schema import scenario_to_json

    assert '"network"' not in scenario_to_json(load_scenario(None))
    assert '"network"' in scenario_to_json(load_scenario(None, ["network.scan.loss=0.1"]))


def test_the_simulator_applies_the_model_to_the_loops_traffic():
    _, clean = _payload_digest([])
    _, lossy = _payload_digest(["network.scan.loss=0.5", "network.telemetry.loss=0.5"])
    scans = sum(v for k, v in clean.items() if "/scan/" in k)
    lossy_scans = sum(v for k, v in lossy.items() if "/scan/" in k)
    # the world publishes every scan (counted at the inner bus: the survivors), agents tick on
    assert 0.35 < lossy_scans / scans < 0.65


def test_scan_delay_is_simulated_time_between_the_worlds_publish_and_the_agents_inbox():
    scn = load_scenario(None, ['sensor="ideal"', "network.scan.delay_s=0.25"])
    timebase = SimTimebase()
    bus = InMemoryBus()
    arrivals = Arrivals(bus, timebase)
    transport, loops = with_network(bus, scn.network, timebase, scn.seed)
    assert loops and isinstance(transport, NetworkTransport)
    sent: list[float] = []
    clock = SimClock(timebase)
    sender = Sender(transport, clock, keys.scan(scn.fleet, 2), 0.2, 20)
    original = transport.publish

    def publish(key, payload):
        sent.append(timebase.now())
        original(key, payload)

    transport.publish = publish  # type: ignore[method-assign]
    run_loops([*loops, sender], timebase)
    assert np.allclose(np.array([t for t, _, _ in arrivals.items]) - np.array(sent), 0.25)
