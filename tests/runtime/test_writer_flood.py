"""A flood by an identity that may write cannot stall the world.

Red-team finding: 160-180k puts/s on ``op/2`` with the operator's credentials made the world
skip 51-74 of ~302 truth samples (world lag up to 2 s) and the true shape error spike to 831 mm.
Here ``phalanx up``'s processes run the paper's square; the operator's credentials flood
``op/2``, or agent 2's own identity (its process replaced by the flooder) floods ``telemetry/2``,
as fast as one process can for a few seconds (niced: in a deployment the writer's CPU is on
another host). The world must keep at least 99 % of its truth samples, counted in its own time
(its truth grid over the flood: a starved or stalled world skips grid points to catch up), fall
no more than 250 ms behind, and the true shape error must stay under 20 mm. The test prints the
world's CPU and the time its threads waited for a CPU (the kernel's schedstat), unflooded and
flooded, so a miss says whether the flood made the world work (its ingestion) or the machine
kept it waiting.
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


def cpu_and_wait_ns(pid: int) -> tuple[int, int]:
    """(CPU time, time runnable but waiting for a CPU) [ns] of every thread of process ``pid``
    so far, from the kernel's ``/proc/<pid>/task/*/schedstat``: how much the world ran, and how
    much the machine kept it waiting."""
    cpu = wait = 0
    for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
        try:
            ran, waited, _ = stat.read_text().split()
        except (OSError, ValueError):
            continue  # a thread that ended between the listing and the read
        cpu, wait = cpu + int(ran), wait + int(waited)
    return cpu, wait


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
    # the world's own record is not limited: a backlog sent in one batch would lose samples
    assert not {keys.truth(name), keys.world_meta(name), keys.world_shape(name)} & set(limited)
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
        world_pid = fleet.children["world"].pid
        t_calm, calm0 = time.time_ns(), cpu_and_wait_ns(world_pid)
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
        t_start, flood0 = time.time_ns(), cpu_and_wait_ns(world_pid)
        assert flooder.popen.wait(FLOOD_S + 30) == 0, flooder.log_text()
        t_end, flood1 = time.time_ns(), cpu_and_wait_ns(world_pid)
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
    # in the world's own time: of its truth grid (one sample per 1/hz of world time) over the
    # flood, the samples it published (a world starved or stalled skips grid points to catch up)
    offset = float(np.median(logged - rec.truth.t))
    w0, w1 = t0 - offset, t1 - offset
    kept = int(np.unique(np.round(rec.truth.t[(rec.truth.t >= w0) & (rec.truth.t <= w1)] * hz)).size)
    grid = int(np.floor(w1 * hz + 1e-6) - np.ceil(w0 * hz - 1e-6)) + 1
    sel = (rec.truth.t >= t0) & (rec.truth.t <= t1)
    error_mm = float(np.abs(shape_errors(rec)[sel]).max()) * 1000.0
    # the world's lag: how far its truth stamps fall behind the wall clock, against before the flood
    lag = logged - rec.truth.t
    outside = lag[~sel]
    lag_ms = float((lag[sel].max() - np.median(outside if len(outside) else lag)) * 1000.0)
    calm_s, flood_s = (t_start - t_calm) / 1e9, (t_end - t_start) / 1e9
    ran_calm, wait_calm = ((b - a) / 1e6 / calm_s for a, b in zip(calm0, flood0))
    ran_flood, wait_flood = ((b - a) / 1e6 / flood_s for a, b in zip(flood0, flood1))
    print(
        f"world CPU {ran_calm:.0f} ms/s calm, {ran_flood:.0f} ms/s flooded; waiting for a CPU "
        f"{wait_calm:.0f} ms/s calm, {wait_flood:.0f} ms/s flooded"
    )
    print(
        f"flood on {kind}/2 as {user}: {rate} puts/s; world steps={steps} late={late}; truth kept {kept} of "
        f"{grid} in world time, logged {during} during the flood (unflooded {calm_hz:.1f} of {hz:g} Hz); "
        f"world lag {lag_ms:.0f} ms; worst true edge error {error_mm:.1f} mm"
    )
    assert rate > 50_000, f"the flooder reached only {rate} puts/s: no flood"
    assert kept >= 0.99 * grid, (
        f"the world kept {kept} of its {grid} truth samples during the flood; it ran {ran_flood:.0f} ms/s "
        f"({ran_calm:.0f} unflooded) and waited {wait_flood:.0f} ms/s for a CPU ({wait_calm:.0f} unflooded)"
    )
    assert lag_ms < 250.0, f"the world fell {lag_ms:.0f} ms behind"
    assert error_mm < SETTLED_MM
