"""A flood by an identity that may write cannot stall the world.

Red-team finding: 160-180k puts/s on ``op/2`` with the operator's credentials made the world
skip 51-74 of ~302 truth samples (world lag up to 2 s) and the true shape error spike to 831 mm.
Here ``phalanx up``'s processes run the paper's square; the operator's credentials flood
``op/2``, or agent 2's own identity (its process replaced by the flooder) floods ``telemetry/2``,
as fast as one process can for a few seconds (niced: in a deployment the writer's CPU is on
another host). The world must keep at least 99 % of the truth samples it keeps unflooded (its
rate in the seconds before the flood, on this machine now: a loaded machine costs samples by
itself), fall no more than 250 ms behind, and the true shape error must stay under 20 mm.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from phalanx.analysis.report import shape_errors
from phalanx.recording import read_recording
from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from tests.runtime.helpers import Process, free_port, wait_until

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
FLOOD_S = 5.0
SETTLED_MM = 20.0


def _world_counts(fleet) -> tuple[int, int]:
    """(steps, late steps) from the world's final log line."""
    text = (fleet.logs / "world.log").read_text()
    m = re.search(r"world stopped steps=(\d+) late_steps=(\d+)", text)
    assert m, text[-2000:]
    return int(m.group(1)), int(m.group(2))


def test_the_router_limits_every_key_of_the_fleet_on_its_own(run_dir):
    conf = runtime_session.router_config(run_dir)
    (item,) = conf["downsampling"]
    assert item["flows"] == ["ingress"] and item["messages"] == ["put"]
    limited = {r["key_expr"]: r["freq"] for r in item["rules"]}
    name = run_dir.fleet
    # one rule per concrete key: Zenoh keeps one timer per rule, so op/* would let op/1 starve op/2
    assert all("*" not in k for k in limited)
    for r in run_dir.robots:
        for kind in keys.PER_ROBOT:
            assert limited[keys.robot_key(name, kind, r)] == runtime_session.ROBOT_KEY_RATE_LIMIT_HZ
    assert limited[keys.truth(name)] == runtime_session.KEY_RATE_LIMIT_HZ
    zenoh.Config.from_json5(runtime_session.router_config_json5(run_dir))  # Zenoh accepts it


@pytest.mark.multiprocess
@pytest.mark.parametrize("kind,user", [("op", "operator"), ("telemetry", "agent-2"), ("cmd", "agent-2")])
def test_a_writer_flooding_its_own_key_does_not_stall_the_world(kind, user, tmp_path):
    from phalanx.runtime.launcher import Fleet

    fleet = Fleet(SCENARIO, [], port=free_port(), run_dir=tmp_path / "run", include_scans=False, play_script=False)
    name = fleet.scenario.fleet
    flooder = None
    try:
        fleet.start()

        def logged(name: str, text: str) -> bool:
            path = fleet.logs / f"{name}.log"
            return path.exists() and text in path.read_text(errors="replace")

        assert wait_until(lambda: logged("world", "world started") and logged("recorder", "recorder writing"), 30.0)
        t_calm = time.time_ns()
        time.sleep(4.0)  # the formation settles; and the control: the world's truth rate unflooded
        if user.startswith("agent-"):  # agent 2 itself turns flooder: its process is replaced
            fleet.stop_child(fleet.children[user])
        # niced: in a deployment the writer runs on its own host (an agent's robot, the operator's
        # laptop), so its own CPU is not the world's; the router's work for the flood still is
        flooder = Process(
            [
                "nice",
                "-n",
                "10",
                sys.executable,
                "-m",
                "tests.runtime.flooder",
                str(fleet.creds(user)),
                keys.robot_key(name, kind, 2),
                str(FLOOD_S),
            ],
            tmp_path / "flooder.log",
        )
        t_start = time.time_ns()
        assert flooder.popen.wait(FLOOD_S + 30) == 0, flooder.log_text()
        t_end = time.time_ns()
        died = [c.name for c in fleet.check() if c.name != user]
    finally:
        if flooder is not None:
            flooder.stop()
        fleet.stop()
    rate = int(re.search(r"flooder sent=\d+ rate=(\d+)", flooder.log_text()).group(1))
    assert not died, died
    steps, late = _world_counts(fleet)
    rec = read_recording(fleet.record)
    hz = fleet.scenario.world.truth_rate_hz
    # on the wall clock of the recording: truth samples logged while the flood ran
    t0, t1 = rec.to_t(t_start) + 0.5, rec.to_t(t_end) - 0.5
    logged = (rec.truth.log_time_ns - rec.time_origin_ns) / 1e9
    during = int(((logged >= t0) & (logged <= t1)).sum())
    # what the world keeps unflooded, on this machine now (a loaded machine already costs samples)
    c0, c1 = rec.to_t(t_calm) + 1.0, rec.to_t(t_start) - 0.2
    calm_hz = float(((logged >= c0) & (logged <= c1)).sum()) / (c1 - c0)
    expected = min(hz, calm_hz) * (t1 - t0)
    sel = (rec.truth.t >= t0) & (rec.truth.t <= t1)
    error_mm = float(np.abs(shape_errors(rec)[sel]).max()) * 1000.0
    # the world's lag: how far its truth stamps fall behind the wall clock, against before the flood
    lag = logged - rec.truth.t
    outside = lag[~sel]
    lag_ms = float((lag[sel].max() - np.median(outside if len(outside) else lag)) * 1000.0)
    print(
        f"flood on {kind}/2 as {user}: {rate} puts/s; world steps={steps} late={late}; truth logged "
        f"{during} of {expected:.0f} expected (unflooded {calm_hz:.1f} of {hz:g} Hz); world lag {lag_ms:.0f} ms; worst true edge error {error_mm:.1f} mm"
    )
    assert rate > 50_000, f"the flooder reached only {rate} puts/s: no flood"
    assert during >= 0.99 * expected - 1, f"{during} truth samples during the flood, {expected:.0f} expected"
    assert lag_ms < 250.0, f"the world fell {lag_ms:.0f} ms behind"
    assert error_mm < SETTLED_MM
