"""No operator input breaks the formation for good (a property test, in the lock-step simulator).

Hypothesis draws sequences of raw puts on ``op/K``, everything the operator's credentials can
put: commands with any finite or extreme value in every field (sigmas up to float32's
3.4e38, scales from 5e-324 to 1.79e308 and below zero, rates of 1e300, wrong or permuted
neighbour lists), sequence numbers that repeat, step or jump half the serial range, bytes that
are no message at all, to one robot or several, with any dwell between them. Then the operator
stops (the keeper's link, a stop at scale 1). In every case the paper's square must be back
within 20 mm of the commanded shape, every robot tracking every neighbour, within 30 s.

The fast stage runs three examples (about 3 s each), the same three every run; the full run is
an environment variable away (fresh random examples, or ``--hypothesis-seed=N`` to repeat a
run), and a failure prints the sequence that broke the formation (not shrunk: an example costs
seconds)::

    PHALANX_HEALING_EXAMPLES=2000 pytest tests/sim/test_self_healing.py

That run stops at the first failure; ``python -m tests.sim.healing_census --examples N`` runs N
examples through the same body and counts (and writes, for a replay) every failing one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import SEQ_MODULUS, OperatorCommand, pack_f32
from tests.sim.harness import SimFleet

EXAMPLES = int(os.environ.get("PHALANX_HEALING_EXAMPLES", "0")) or None
"""None: the fast stage's few examples, the same ones every run (derandomized)."""
SCENARIO = load_scenario("paper_static_calibrated")
RECOVER_S = 30.0
BAND_M = 0.02
HELD_S = 2.0
"""Back means within the band, every track held, for this long [s]."""

F32_MAX = float(np.finfo(np.float32).max)
# the values that break things are the large and the merely wrong: drawn often, beside any float
sigmas = st.one_of(
    st.sampled_from([0.0, F32_MAX, -F32_MAX, 1e-45, 0.1, -0.3, 1.0, -3.0, 1e6]),
    st.floats(min_value=-5.0, max_value=5.0),
    st.floats(width=32, allow_nan=False, allow_infinity=False),
)
scales = st.one_of(
    st.sampled_from([1.79e308, 5e-324, 0.75, 1.5, 1.0, 0.5, 3.0, 1e-300, 100.0]),
    st.floats(min_value=0.0, max_value=5.0, exclude_min=True),
    st.floats(allow_nan=False, allow_infinity=False),  # zero and below too: refused by every robot
)
rates = st.one_of(st.sampled_from([0.0, 1e300, -1e300, 0.025, 5.0]), st.floats(allow_nan=False, allow_infinity=False))
seq_steps = st.one_of(
    st.integers(1, 5000),
    st.sampled_from(
        [0, SEQ_MODULUS // 2 - 1, SEQ_MODULUS // 2, SEQ_MODULUS - 1]
    ),  # the same, the farthest newer, older
)
dwells = st.sampled_from([0.0, 0.05, 0.3, 1.0, 3.0, 8.0])


@dataclass(frozen=True)
class Put:
    """One burst of puts: to ``robots``, each a command built from ``fields`` (or ``garbage``
    bytes), at the seq in force plus ``seq_step``; then ``dwell_s`` [s] of simulated time."""

    robots: tuple[int, ...]
    seq_step: int
    fields: tuple[tuple[list[float], list[float], list[float], float, float, float, bool], ...]
    garbage: bytes | None
    dwell_s: float

    def payloads(self, fleet: SimFleet, seq: int) -> list[tuple[int, bytes]]:
        out = []
        for robot, (t, r, g, scale, target, rate, reverse) in zip(self.robots, self.fields):
            if self.garbage is not None:
                out.append((robot, self.garbage))
                continue
            nbrs = fleet.keeper.model.neighbors(robot)
            k = len(nbrs)
            cmd = OperatorCommand(
                robot=robot,
                seq=seq,
                neighbors=nbrs[::-1] if reverse else nbrs,
                sigma_translation=pack_f32((t * k)[:k]),
                sigma_rotation=pack_f32((r * k)[:k]),
                sigma_scaling=pack_f32((g * k)[:k]),
                scale=scale,
                scale_target=target,
                scale_rate=rate,
                label="raw",
            )
            out.append((robot, encode(cmd)))
        return out


def per_robot() -> st.SearchStrategy:
    arrays = st.lists(sigmas, min_size=1, max_size=3)
    return st.tuples(arrays, arrays, arrays, scales, scales, rates, st.booleans())


@st.composite
def puts(draw) -> Put:
    robots = tuple(draw(st.lists(st.integers(1, SCENARIO.n), min_size=1, max_size=SCENARIO.n, unique=True)))
    garbage = draw(st.one_of(st.none(), st.none(), st.none(), st.none(), st.binary(max_size=48)))
    fields = tuple(draw(per_robot()) for _ in robots)
    return Put(robots, draw(seq_steps), fields, garbage, draw(dwells))


def recovered_within(fleet: SimFleet, seconds: float) -> tuple[bool, float]:
    """Run up to ``seconds`` [s]; ``(back, shape error at the end [m])``: back once every track
    is held and the shape is within the band for ``HELD_S``."""
    end, since = fleet.t + seconds, None
    while fleet.t < end - 1e-9:
        fleet.run_until(min(fleet.t + 0.5, end))
        ok = fleet.shape_error() < BAND_M and all(all(t.tracked) for t in fleet.telemetry.values())
        since = (since if since is not None else fleet.t) if ok else None
        if since is not None and fleet.t - since >= HELD_S:
            return True, fleet.shape_error()
    return False, fleet.shape_error()


sequences = st.lists(puts(), min_size=1, max_size=6)
"""What one example puts: up to six bursts."""


@settings(
    max_examples=EXAMPLES or 3,
    derandomize=EXAMPLES is None,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: an example costs seconds; the failing one is printed
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(sequences)
def test_any_raw_operator_input_then_a_stop_leaves_the_formation_whole_within_30_s(bursts):
    back, error, tracked = run_example(bursts)
    assert back, f"{RECOVER_S:g} s after the stop: shape error {error * 1000:.0f} mm, tracked {tracked}"


def run_example(bursts: list[Put]) -> tuple[bool, float, dict[int, tuple[bool, ...]]]:
    """Settle the square, put ``bursts``, stop through the keeper, wait up to :data:`RECOVER_S`:
    ``(back, shape error at the end [m], each robot's tracked flags)``."""
    fleet = SimFleet(SCENARIO)
    fleet.run_until(6.0)  # the calibrated square settles in under 5 s
    seq = fleet.telemetry[1].operator_seq
    for burst in bursts:
        seq = (seq + burst.seq_step) % SEQ_MODULUS
        for robot, payload in burst.payloads(fleet, seq):
            fleet.bus.publish(keys.op(SCENARIO.fleet, robot), payload)
        fleet.run_until(fleet.t + burst.dwell_s)
    fleet.send(ShapeMotion())  # the operator's stop, at scale 1, through the keeper
    back, error = recovered_within(fleet, RECOVER_S)
    return back, error, {r: tuple(t.tracked) for r, t in fleet.telemetry.items()}
