"""A flood on one key must not starve the recorder of the others.

A legitimate sender (the key's own credentials) floods ``op/2``, ``scan/2`` or ``cmd/2`` as fast
as one process can (~100-200k puts/s here) while the world publishes ``truth`` at 20 Hz and
``world/meta`` at 2 Hz. The recorder runs as its own process (``phalanx record``). Every truth
and world/meta sample must be in the file, and the flooded key is held to its budget.

Regression: with one shared queue, truth fell from 600 to 76-148 samples per 30 s.
"""

from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from phalanx.recording import read_recording
from phalanx.runtime.recorder import KEY_BUDGET_HZ
from phalanx.runtime.session import ROBOT_KEY_RATE_LIMIT_HZ
from phalanx.runtime.transport import publisher_options
from phalanx.wire import codec, keys
from phalanx.wire.messages import Truth, WorldMeta, pack_f32
from tests.runtime.helpers import Process, free_port, wait_for_recording, wait_matched

pytestmark = pytest.mark.multiprocess

FLOOD_S = 8.0
TRUTH_HZ = 20.0
META_HZ = 2.0


def record_argv(credentials, out) -> list[str]:
    return [sys.executable, "-m", "phalanx", "record", "--credentials", str(credentials), "--out", str(out)]


# (the world's own scan key is not flooded here: this test publishes the truth as the world,
# and the router admits one session per world identity)
@pytest.mark.parametrize("kind,user", [("op", "operator"), ("telemetry", "agent-2"), ("cmd", "agent-2")])
def test_truth_and_meta_stay_whole_under_a_flood_on_one_key(kind, user, router, open_client, tmp_path):
    run, fleet = router.run_dir, router.run_dir.fleet
    out = tmp_path / "flood.mcap"
    recorder = Process(record_argv(run.credentials_file("recorder"), out), tmp_path / "recorder.log")
    flooder = None
    sent_truth = sent_meta = 0
    try:
        assert recorder.wait_for_log("recorder writing", 20), recorder.log_text()
        world = open_client("world")
        # as the world publishes them (phalanx.runtime.transport)
        truth_pub = world.declare_publisher(keys.truth(fleet), **publisher_options(keys.truth(fleet)))
        meta_pub = world.declare_publisher(keys.world_meta(fleet), **publisher_options(keys.world_meta(fleet)))
        assert wait_matched(truth_pub, meta_pub), "the recorder's subscriptions never reached the world"
        flood_key = keys.robot_key(fleet, kind, 2)
        flooder = Process(
            [sys.executable, "-m", "tests.runtime.flooder", str(run.credentials_file(user)), flood_key, str(FLOOD_S)],
            tmp_path / "flooder.log",
        )
        z = pack_f32(np.zeros(6))
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < FLOOD_S + 1.0:
            truth_pub.put(
                codec.encode(Truth(stamp=k / TRUTH_HZ, positions=z, headings=pack_f32(np.zeros(3)), velocities=z))
            )
            sent_truth += 1
            if k % int(TRUTH_HZ / META_HZ) == 0:
                meta_pub.put(
                    codec.encode(WorldMeta(fleet=fleet, stamp=k / TRUTH_HZ, sensor="lidar", scenario_json="{}"))
                )
                sent_meta += 1
            k += 1
            time.sleep(max(0.0, start + k / TRUTH_HZ - time.monotonic()))
        assert flooder.popen.wait(20) == 0, flooder.log_text()

        def holds_everything_sent(rec) -> bool:
            counts = rec.message_counts
            return counts.get(keys.truth(fleet), 0) >= sent_truth and counts.get(keys.world_meta(fleet), 0) >= sent_meta

        # what is still in the router or the recorder's rings is written before the recorder stops
        wait_for_recording(out, holds_everything_sent, timeout_s=30.0)
    finally:
        if flooder is not None:
            flooder.stop()
        code = recorder.stop(signal.SIGTERM, timeout_s=20)
    flood_log, rec_log = flooder.log_text(), recorder.log_text()
    rate = int(re.search(r"flooder sent=\d+ rate=(\d+)", flood_log).group(1))
    print(f"flood on {kind}/2: {rate} puts/s; truth sent {sent_truth}, meta sent {sent_meta}")
    assert code == 0, rec_log
    # a flood whatever the machine's load: five times the recorder's own budget, 25 times the
    # router's limit (idle, the flooder reaches 100-200k puts/s; at load 20 a tenth of that)
    assert rate > 5 * KEY_BUDGET_HZ, f"the flooder reached only {rate} puts/s: no flood"
    rec = read_recording(out, include_scans=True)
    got_truth = rec.message_counts.get(keys.truth(fleet), 0)
    got_meta = rec.message_counts.get(keys.world_meta(fleet), 0)
    flooded = rec.message_counts.get(flood_key, 0)
    print(f"recorded truth {got_truth}/{sent_truth}, meta {got_meta}/{sent_meta}, {flood_key} {flooded}")
    assert got_truth == sent_truth, rec_log[-2000:]
    assert got_meta == sent_meta, rec_log[-2000:]
    # the flooded key is held to the router's per-key limit, below the recorder's own budget
    # (which a flood from a router without the limit meets: test_recorder_budget)
    assert ROBOT_KEY_RATE_LIMIT_HZ < KEY_BUDGET_HZ
    assert 0 < flooded <= ROBOT_KEY_RATE_LIMIT_HZ * (FLOOD_S + 3.0)


def test_a_running_fleet_records_truth_whole_while_op2_is_flooded(tmp_path):
    """The finding as it was made: ``phalanx up``'s processes, the operator's credentials flooding
    ``op/2`` for 10 s; the recording keeps 20 Hz truth without gaps, and the report is built."""
    from phalanx.runtime.launcher import Fleet, write_report

    scenario = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"
    fleet = Fleet(scenario, [], port=free_port(), run_dir=tmp_path / "run", include_scans=False, play_script=False)
    flood_s = 10.0
    try:
        fleet.start()
        robots = [r.id for r in fleet.scenario.robots]
        # the fleet is up once its recording holds truth and every robot's telemetry
        assert wait_for_recording(
            fleet.record, lambda rec: len(rec.truth) > 0 and all(r in rec.telemetry for r in robots), timeout_s=60.0
        ), "the fleet never showed up in its recording"
        flooder = Process(
            [
                sys.executable,
                "-m",
                "tests.runtime.flooder",
                str(fleet.creds("operator")),
                keys.op(fleet.scenario.fleet, 2),
                str(flood_s),
            ],
            tmp_path / "flooder.log",
        )
        t_start = time.time_ns()
        assert flooder.popen.wait(flood_s + 20) == 0, flooder.log_text()
        t_end = time.time_ns()
        flooder.stop()
        # truth stamped 1 s after the flood is recorded: the samples of the flood are all through
        assert wait_for_recording(fleet.record, lambda rec: rec.truth.t[-1] > rec.to_t(t_end) + 1.0, timeout_s=30.0), (
            "the recording stopped growing after the flood"
        )
        died = fleet.check()
    finally:
        fleet.stop()
    rate = int(re.search(r"flooder sent=\d+ rate=(\d+)", flooder.log_text()).group(1))
    assert not died, [c.name for c in died]
    rec = read_recording(fleet.record)
    # on the world's own clock (truth stamps), so a late world or a busy recorder shifts nothing
    t0, t1 = rec.to_t(t_start) + 0.5, rec.to_t(t_end) - 0.5
    during = (rec.truth.t >= t0) & (rec.truth.t <= t1)
    hz = fleet.scenario.world.truth_rate_hz
    expected = hz * (t1 - t0)
    gaps = np.diff(rec.truth.t[during])
    latency = (rec.truth.log_time_ns[during] - rec.time_origin_ns) / 1e9 - rec.truth.t[during]
    print(
        f"fleet flood on op/2 at {rate} puts/s: {during.sum()} truth samples in {t1 - t0:.1f} s (expected "
        f"{expected:.0f}), largest stamp gap {gaps.max():.3f} s, recording latency p50/max "
        f"{np.median(latency):.3f}/{latency.max():.3f} s, op/2 recorded "
        f"{rec.message_counts.get(keys.op(fleet.scenario.fleet, 2), 0)}"
    )
    world_log = (fleet.logs / "world.log").read_text()
    published = int(re.search(r"world stopped .* truths=(\d+)", world_log).group(1))
    print(
        f"the world published {published} truth samples, the recording has {len(rec.truth)}; "
        + re.search(r"world stopped (.*)", world_log).group(1)
    )
    assert rate > 5 * KEY_BUDGET_HZ, f"the flooder reached only {rate} puts/s: no flood"
    # every truth sample the world published is in the file (before: 13-25 %, gaps of 3.7 s),
    # but those sent before it learnt of the recorder's subscription (the first recorded stamp
    # says how many: a loaded machine takes longer to propagate it); a world that is itself late
    # on a loaded machine skips samples (and logs late_steps)
    before_recorder = int(round(rec.truth.t[0] * hz))
    assert len(rec.truth) >= published - before_recorder - 1
    assert during.sum() >= 0.7 * expected
    assert gaps.max() < 1.0
    assert write_report(fleet.record)
    assert fleet.record.with_suffix(".report.json").exists()
