"""What the live recorder spends per message at swarm size, and whether it keeps up.

Runs a lattice of ``--agents`` robots (as ``phalanx up --agents N`` builds it) lock-stepped for
``--duration`` simulated seconds and keeps every sample the recorder's user would receive (its
keys, ``roles.RECORDER``; scans included, as the live recorder records them), then passes them,
in order, through the live recorder's path for one sample: its key's budget
(``runtime.recorder.KeyBudget``), the validating decoder, and the MCAP writer with Foxglove's
channels, into a file. Prints per key kind: messages per simulated second, payload bytes, CPU
per message and the share of a core it needs live, the samples the key budget refused, and
each kind's busiest 5 ms poll against the ring's pop limit (``MAX_POPS_PER_POLL``).

    .venv/bin/python benchmarks/bench_recorder.py [--agents 256] [--duration 2] [--sensor lidar]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from phalanx import roles
from phalanx.build import build_lockstep
from phalanx.clock import SimTimebase
from phalanx.loop import run_loops
from phalanx.recording import McapRecorder
from phalanx.runtime.recorder import KEY_BUDGET_HZ, MAX_POPS_PER_POLL, POLL_S, KeyBudget
from phalanx.runtime.supervisor import fleet_size_overrides
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import codec

EXAMPLE = "paper_static_calibrated"


def kind_of(key: str, fleet: str) -> str:
    """``scan``, ``telemetry``, ``truth``, ``world/meta``... of ``phalanx/<fleet>/<kind>[/<robot>]``."""
    rest = key[len(f"phalanx/{fleet}/") :]
    head, _, tail = rest.rpartition("/")
    return head if tail.isdigit() else rest


def collect(agents: int, duration_s: float, sensor: str) -> tuple[str, list[tuple[str, bytes, float]]]:
    """The fleet's name and every sample the recorder would receive: (key, payload, simulated time [s])."""
    overrides = [f'sensor="{sensor}"']
    scenario = load_scenario(EXAMPLE, overrides) if agents == 4 else fleet_size_overrides(EXAMPLE, overrides, agents)[1]
    assert isinstance(scenario, Scenario)
    bus = InMemoryBus()
    timebase = SimTimebase()
    samples: list[tuple[str, bytes, float]] = []

    def keep(key: str, payload: bytes) -> None:
        samples.append((key, payload, timebase.now()))

    for expr in roles.RECORDER.read_exprs(scenario.fleet):
        bus.subscribe(expr, keep)
    run_loops(build_lockstep(scenario, timebase, lambda role, robot: bus).loops, timebase, until=duration_s)
    return scenario.fleet, samples


def record(fleet: str, samples: list[tuple[str, bytes, float]], path: Path) -> tuple[float, int]:
    """CPU seconds of the live recorder's path for ``samples``, and the samples over budget."""
    budget = KeyBudget(KEY_BUDGET_HZ)
    decoder = codec.any_decoder(fleet)
    refused = 0
    with McapRecorder(path, fleet, foxglove=True) as writer:
        cpu = time.process_time()
        for n, (key, payload, t) in enumerate(samples):
            if not budget.admit(key, t):  # arriving at their simulated times, as in a run in real time
                refused += 1
                continue
            msg = decoder.decode(key, payload)
            if msg is not None:
                writer.write(key, msg, log_time_ns=n)
        cpu = time.process_time() - cpu
    return cpu, refused


def main(agents: int, duration_s: float, sensor: str) -> None:
    fleet, samples = collect(agents, duration_s, sensor)
    by_kind: dict[str, list[tuple[str, bytes, float]]] = defaultdict(list)
    for s in samples:
        by_kind[kind_of(s[0], fleet)].append(s)
    print(
        f"recorder path for {agents} robots ({sensor}), {duration_s:g} simulated s: {len(samples)} samples; "
        f"CPU per message and the share of a core at the live rate"
    )
    print("| kind | messages/s | bytes each | CPU per message | share of a core | over budget | busiest poll |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        total_cpu, total_refused = record(fleet, samples, Path(tmp) / "all.mcap")
        for kind, items in sorted(by_kind.items(), key=lambda kv: -len(kv[1])):
            cpu, refused = record(fleet, items, Path(tmp) / "kind.mcap")
            rate = len(items) / duration_s
            size = sum(len(p) for _, p, _ in items) / len(items)
            # the most samples of this kind the writer finds in one poll if they arrive on time
            polls = Counter(int(t / POLL_S) for _, _, t in items)
            print(
                f"| {kind} | {rate:.0f} | {size:.0f} | {1e6 * cpu / len(items):.0f} us | "
                f"{100 * cpu / duration_s:.1f} % | {refused} | {max(polls.values())} of {MAX_POPS_PER_POLL} |"
            )
    print(
        f"all kinds together: {1e6 * total_cpu / len(samples):.0f} us per message, "
        f"{100 * total_cpu / duration_s:.1f} % of a core live; {total_refused} over budget"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=256, help="robots (4: the paper's square; more: a lattice)")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds of traffic")
    parser.add_argument("--sensor", default="lidar", choices=["lidar", "ideal"])
    args = parser.parse_args()
    main(args.agents, args.duration, args.sensor)
