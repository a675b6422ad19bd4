"""The lock-step fleet opened up for tests: the loops ``phalanx sim`` runs, built by the same
builder (:func:`phalanx.build.build_lockstep`), on the bus, with handles on the world, the
keeper and the agents, so a test can drive, fault and measure them. The script player is built
but not run (tests drive the keeper's link themselves).

``fleet = SimFleet(scenario)``; ``fleet.run_until(t)`` [s; simulated]; ``fleet.send(motion)``
sends through the operator's link; ``fleet.keeper_alive = False`` stops the keeper's
republishing (as a ``kill -9`` would); ``fleet.shape_error(scale)`` [m] the worst edge's
|true distance - scale d| from ground truth.
"""

from __future__ import annotations

import numpy as np

from phalanx.build import TransportFor, build_lockstep
from phalanx.clock import SimTimebase
from phalanx.loop import run_loops
from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.schema import Scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import Telemetry


class SimFleet:
    def __init__(self, scenario: Scenario, transport_for: TransportFor | None = None):
        self.scenario = scenario
        self.timebase = SimTimebase()
        self.bus = InMemoryBus()
        built = build_lockstep(scenario, self.timebase, transport_for or (lambda role, robot: self.bus))
        self.built = built
        self.server = built.world
        self.world = built.world.world
        self.keeper = built.keeper
        self.keeper_alive = True
        self.agents = built.agents
        self.telemetry: dict[int, Telemetry] = {}
        decoder = decoder_for_kind("telemetry", scenario.fleet)

        def keep(key: str, payload: bytes) -> None:
            msg = decoder.decode(key, payload)
            if msg is not None:
                self.telemetry[msg.robot] = msg

        self.bus.subscribe(keys.telemetry(scenario.fleet, "*"), keep)

    @property
    def t(self) -> float:
        return self.timebase.now()

    def run_until(self, t: float) -> None:
        loops = [self.server, *self.agents] + ([self.keeper] if self.keeper_alive else [])
        run_loops(loops, self.timebase, until=t)

    def send(self, motion: ShapeMotion) -> int:
        return self.keeper.link.send(motion)

    def shape_error(self, scale: float = 1.0) -> float:
        p = self.world.positions
        e = self.scenario.edge_index()
        dist = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
        return float(np.max(np.abs(dist - scale * np.asarray(self.scenario.distances_m))))

    def speeds(self) -> np.ndarray:
        """Every robot's true speed now [m/s]."""
        return np.linalg.norm(self.world.velocities, axis=1)

    def run_sampling(self, t_end: float, every_s: float, scale_of=lambda t: 1.0) -> list[tuple[float, float, float]]:
        """Run to ``t_end`` and sample ``(t, shape error [m], max speed [m/s])`` every ``every_s``."""
        out = []
        while self.t < t_end - 1e-9:
            self.run_until(min(self.t + every_s, t_end))
            out.append((self.t, self.shape_error(scale_of(self.t)), float(self.speeds().max())))
        return out
