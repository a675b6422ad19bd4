"""The status and its verdict tell the truth: the findings of the old table, reproduced.

- every track lost while the true error is 337 mm: the old table showed ``max |e| 0.0``
  (an untracked neighbour's error is sent as 0);
- non-finite telemetry: the old table froze at its last finite value (1.9 mm);
- ``up`` exited 0 in both: the verdict is unhealthy.

Samples are real wire messages, encoded and decoded as the launcher's monitor gets them.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from rich.console import Console

from phalanx.runtime.status import STALE_S, FleetStatus, verdict
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import OperatorCommand, Truth, pack_f32
from tests.factories import telemetry


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(None)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def feed_robot(status, scn, robot, errors=None, tracked=True, **kw):
    nb = scn.robots[robot - 1].neighbors
    errors = np.zeros(len(nb)) if errors is None else errors
    status.receive(
        keys.telemetry(scn.fleet, robot),
        encode(telemetry(robot, nb, errors=errors, tracked=[tracked] * len(nb), estimates=[True] * len(nb), **kw)),
    )


def feed_truth(status, scn, positions, stamp=1.0):
    p = np.asarray(positions, dtype=float)
    status.receive(
        keys.truth(scn.fleet),
        encode(
            Truth(
                stamp=stamp,
                positions=pack_f32(p),
                headings=pack_f32(np.zeros(len(p))),
                velocities=pack_f32(np.zeros_like(p)),
            )
        ),
    )


def shape(scn, side_stretch=0.0):
    """The desired square, robot 1 pulled ``side_stretch`` [m] away along -x."""
    p = np.array([r.position_m for r in scn.robots], dtype=float)
    p = scn.shape_positions() if hasattr(scn, "shape_positions") else p
    p = np.array(p, dtype=float)
    p[0, 0] -= side_stretch
    return p


def true_max_edge_error(scn, p) -> float:
    """Independent: | |p_i - p_j| - d_ij | over the edges, written out."""
    worst = 0.0
    for (i, j), d in zip(scn.edges, scn.distances_m):
        dx, dy = p[i - 1][0] - p[j - 1][0], p[i - 1][1] - p[j - 1][1]
        worst = max(worst, abs(math.sqrt(dx * dx + dy * dy) - d))
    return worst


def render(table) -> str:
    out = io.StringIO()
    Console(file=out, width=240, color_system=None).print(table)
    return out.getvalue()


def cells(text: str, column: str) -> dict[str, str]:
    """``process -> cell`` of one column of a rendered table."""
    header = [c.strip() for c in next(ln for ln in text.splitlines() if "┃" in ln).split("┃")]
    lines = [ln for ln in text.splitlines() if ln.count("│") > 2]
    k = header.index(column)
    return {row[1]: row[k] for row in ([c.strip() for c in ln.split("│")] for ln in lines)}


def test_every_track_lost_with_a_337_mm_shape_error_is_not_a_zero_error(scenario):
    clock = Clock()
    st = FleetStatus(scenario, clock=clock)
    p = shape(scenario, 0.337)
    expected = true_max_edge_error(scenario, p)
    assert expected == pytest.approx(0.337, abs=0.05)
    for r in scenario.robots:
        feed_robot(st, scenario, r.id, tracked=False)  # errors are 0 on the wire for untracked
    feed_truth(st, scenario, p)
    snap = st.snapshot()
    assert snap["true_error_mm"] == pytest.approx(expected * 1e3, abs=0.01)
    for r in snap["robots"].values():
        assert r["tracked"] == 0 and r["lost_pct"] == 100.0
        assert math.isnan(r["worst_error_mm"])  # no measurement, not 0.0
    text = render(st.table("t", {f"agent-{r.id}": (1, True, "") for r in scenario.robots}))
    assert set(cells(text, "max |e| [mm]").values()) == {"lost"}  # the old table: 0.0
    assert cells(text, "tracked")["agent-1"] == "0/2"
    assert set(cells(text, "nbrs lost [%]").values()) == {"100"}
    assert set(cells(text, "gaps [%]").values()) == {"0"}
    v = verdict(snap)
    assert not v.healthy
    assert any("tracks lost" in r for r in v.reasons)
    assert any("beyond the 20 mm band" in r for r in v.reasons)


def test_non_finite_telemetry_shows_and_fails_instead_of_freezing_at_the_last_value(scenario):
    clock = Clock()
    st = FleetStatus(scenario, clock=clock)
    nb = scenario.robots[0].neighbors
    feed_robot(st, scenario, 1, errors=np.full(len(nb), 0.0019))
    assert st.snapshot()["robots"][1]["worst_error_mm"] == pytest.approx(1.9, abs=1e-3)
    clock.t += 0.2
    feed_robot(st, scenario, 1, errors=np.full(len(nb), np.nan), muhat=np.full(len(nb), -np.inf), seq=2)
    r = st.snapshot()["robots"][1]
    assert r["worst_error_mm"] != pytest.approx(1.9, abs=1e-3)
    # the codec drops the non-finite sample: the row says so instead of keeping 1.9 mm
    assert math.isinf(r["worst_error_mm"]) and r["nonfinite"] == 1
    assert r["last_heard_s"] == 0.0
    assert cells(render(st.table("t", {"agent-1": (1, True, "")})), "max |e| [mm]")["agent-1"] == "non-finite"
    assert any("non-finite telemetry from robot 1" in x for x in verdict(st.snapshot()).reasons)


def test_a_healthy_fleet_is_healthy_and_rows_go_stale_visibly(scenario):
    clock = Clock()
    st = FleetStatus(scenario, clock=clock)
    st.receive(
        keys.op(scenario.fleet, 1),
        encode(
            OperatorCommand(
                robot=1,
                seq=77,
                neighbors=[2, 4],
                sigma_translation=pack_f32([0, 0]),
                sigma_rotation=pack_f32([0, 0]),
                sigma_scaling=pack_f32([0, 0]),
                label="stop",
            )
        ),
    )
    for r in scenario.robots:
        feed_robot(st, scenario, r.id, errors=np.full(len(r.neighbors), 0.003), operator_seq=77)
    feed_truth(st, scenario, shape(scenario, 0.004))
    snap = st.snapshot()
    assert snap["robots"][1]["label"] == "stop" and snap["robots"][1]["operator_seq"] == 77
    assert snap["robots"][1]["on_time_pct"] == 100.0
    v = verdict(snap)
    assert v.healthy, v.reasons
    assert verdict(snap, dead=["world"]).reasons == ["process dead: world"]
    assert not verdict(snap, report_error="boom").healthy
    assert verdict(snap, duplicate_logins=["agent-2"]).reasons == ["two sessions logged in as agent-2"]
    assert "DUPLICATE LOGIN agent-2 (2 sessions)" in st.fleet_line(duplicate_logins={"agent-2": 2})
    assert "DUPLICATE" not in st.fleet_line(duplicate_logins={})
    clock.t += STALE_S + 0.1
    text = render(st.table("t", {"agent-1": (1, True, "")}))
    assert "STALE" in text
    assert any("no telemetry lately" in x for x in verdict(st.snapshot()).reasons)


def test_world_lag_and_late_truth_from_the_truth_stream(scenario):
    clock = Clock()
    st = FleetStatus(scenario, clock=clock)
    p = shape(scenario)
    period = 1.0 / scenario.world.truth_rate_hz
    for k in range(5):
        feed_truth(st, scenario, p, stamp=k * period)
        clock.t += period
    clock.t += 2.0  # the world stalls for 2 s of wall time, then resumes where it was
    feed_truth(st, scenario, p, stamp=5 * period)
    snap = st.snapshot()
    assert snap["late_truths"] == 1
    assert snap["world_lag_ms"] == pytest.approx(2000.0, abs=1.0)


@pytest.mark.parametrize(("stretch_m", "healthy"), [(0.03, True), (0.05, False)])
def test_a_16_robot_lattice_is_judged_by_its_own_band(stretch_m, healthy):
    from phalanx.runtime.supervisor import fleet_size_overrides
    from phalanx.scenario.examples import find_scenario

    _, scn = fleet_size_overrides(find_scenario(None), [], 16)
    st = FleetStatus(scn, clock=Clock())
    for r in scn.robots:
        feed_robot(st, scn, r.id)
    p = np.array(scn.shape_positions(), dtype=float)
    p[0, 0] -= stretch_m
    feed_truth(st, scn, p)
    snap = st.snapshot()
    expected = true_max_edge_error(scn, p)
    assert snap["true_error_mm"] == pytest.approx(expected * 1e3, abs=0.01)
    assert snap["band_mm"] == pytest.approx(40.0)  # 20 mm * sqrt(16 / 4)
    v = verdict(snap)
    assert v.healthy is healthy, v.reasons
    assert healthy or any(f"{expected * 1e3:.1f} mm beyond the 40 mm band of 16 robots" in r for r in v.reasons)
    assert not verdict(snap, band_m=0.02).healthy  # the square's band would fail both
