"""Drive the world loop alone with scripted commands and hash the bytes it publishes.

The world is built as ``phalanx sim`` and ``phalanx world`` build it
(:func:`phalanx.build.build_world`), on an in-memory bus and simulated time; every robot gets a
new velocity command every 0.2 s on its own phase (its tick phase), turning slowly, as an agent
would send one, and the world is stepped to each command's time. ``published_digest`` returns
the sha256 of every ``scan/K`` sample (key and payload, in publishing order) and their count;
``drive`` is the scripted drive alone (``benchmarks/bench_world.py`` times it).
"""

from __future__ import annotations

import hashlib
import math

from phalanx.build import build_world
from phalanx.clock import SimClock, SimTimebase
from phalanx.runtime.supervisor import fleet_size_overrides
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import VelocityCommand
from phalanx.world.loop import WorldServer

COMMAND_PERIOD_S = 0.2
SPEED_M_S = 0.05


def fleet(agents: int, overrides: list[str] | None = None) -> Scenario:
    """The paper's calibrated square (4) or the lattice ``phalanx up --agents N`` makes."""
    base = list(overrides or [])
    if agents == 4:
        return load_scenario("paper_static_calibrated", base)
    return fleet_size_overrides("paper_static_calibrated", base, agents)[1]  # type: ignore[arg-type]


def published_digest(scenario: Scenario, duration_s: float) -> tuple[str, int]:
    """sha256 of the scans the world publishes in ``duration_s`` [s] of scripted commands, and their count."""
    timebase = SimTimebase()
    bus = InMemoryBus()
    digest = hashlib.sha256()
    count = 0

    def tap(key: str, payload: bytes) -> None:
        nonlocal count
        digest.update(key.encode() + b"\0" + payload)
        count += 1

    bus.subscribe(keys.scan(scenario.fleet, "*"), tap)
    drive(build_world(scenario, bus, SimClock(timebase)), scenario, duration_s)
    return digest.hexdigest(), count


def drive(server: WorldServer, scenario: Scenario, duration_s: float, speed_m_s: float = SPEED_M_S) -> None:
    """Step ``server`` through ``duration_s`` [s] of simulated time, every robot sending a new
    velocity command of ``speed_m_s`` [m/s] every 0.2 s on its own tick phase, turning slowly."""
    n = scenario.n
    next_cmd = [r.tick_phase_s % COMMAND_PERIOD_S for r in scenario.robots]
    seq = [0] * n
    cmd_keys = [keys.cmd(scenario.fleet, i + 1) for i in range(n)]
    while (t := min(next_cmd)) <= duration_s:
        server.step(t)
        i = next_cmd.index(t)
        angle = 0.3 * t + i
        seq[i] += 1
        cmd = VelocityCommand(
            robot=i + 1, seq=seq[i], stamp=t, vx=speed_m_s * math.cos(angle), vy=speed_m_s * math.sin(angle)
        )
        server.receive(cmd_keys[i], encode(cmd))
        next_cmd[i] += COMMAND_PERIOD_S
    server.step(duration_s)
