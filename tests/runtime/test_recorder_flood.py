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

import numpy as np
import pytest

from phalanx.recording import read_recording
from phalanx.runtime.recorder import KEY_BUDGET_HZ
from phalanx.wire import codec, keys
from phalanx.wire.messages import Truth, WorldMeta, pack_f32
from phalanx.runtime.transport import publisher_priority
from tests.runtime.conftest import Process, SETTLE_S

pytestmark = pytest.mark.multiprocess

FLOOD_S = 8.0
TRUTH_HZ = 20.0
META_HZ = 2.0


def record_argv(credentials, out) -> list[str]:
    return [sys.executable, "-m", "phalanx", "record", "--credentials", str(credentials), "--out", str(out)]


@pytest.mark.parametrize("kind,user", [("op", "operator"), ("scan", "world"), ("cmd", "agent-2")])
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
        truth_pub = world.declare_publisher(keys.truth(fleet), priority=publisher_priority(keys.truth(fleet)))
        meta_pub = world.declare_publisher(keys.world_meta(fleet),
                                           priority=publisher_priority(keys.world_meta(fleet)))
        time.sleep(SETTLE_S)
        flood_key = keys.robot_key(fleet, kind, 2)
        flooder = Process([sys.executable, "-m", "tests.runtime.flooder", str(run.credentials_file(user)),
                           flood_key, str(FLOOD_S)], tmp_path / "flooder.log")
        z = pack_f32(np.zeros(6))
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < FLOOD_S + 1.0:
            truth_pub.put(codec.encode(Truth(stamp=k / TRUTH_HZ, positions=z, headings=pack_f32(np.zeros(3)),
                                             velocities=z)))
            sent_truth += 1
            if k % int(TRUTH_HZ / META_HZ) == 0:
                meta_pub.put(codec.encode(WorldMeta(fleet=fleet, stamp=k / TRUTH_HZ, sensor="lidar",
                                                    scenario_json="{}")))
                sent_meta += 1
            k += 1
            time.sleep(max(0.0, start + k / TRUTH_HZ - time.monotonic()))
        assert flooder.popen.wait(20) == 0, flooder.log_text()
        time.sleep(1.0)
    finally:
        if flooder is not None:
            flooder.stop()
        code = recorder.stop(signal.SIGTERM, timeout_s=20)
    flood_log, rec_log = flooder.log_text(), recorder.log_text()
    rate = int(re.search(r"flooder sent=\d+ rate=(\d+)", flood_log).group(1))
    print(f"flood on {kind}/2: {rate} puts/s; truth sent {sent_truth}, meta sent {sent_meta}")
    assert code == 0, rec_log
    assert rate > 20_000, f"the flooder reached only {rate} puts/s: no flood"
    rec = read_recording(out, include_scans=True)
    got_truth = rec.message_counts.get(keys.truth(fleet), 0)
    got_meta = rec.message_counts.get(keys.world_meta(fleet), 0)
    flooded = rec.message_counts.get(flood_key, 0)
    print(f"recorded truth {got_truth}/{sent_truth}, meta {got_meta}/{sent_meta}, {flood_key} {flooded}")
    assert got_truth == sent_truth, rec_log[-2000:]
    assert got_meta == sent_meta, rec_log[-2000:]
    # the flooded key is held to its budget (plus one second's burst)
    assert 0 < flooded <= KEY_BUDGET_HZ * (FLOOD_S + 3.0)
    assert re.search(r"recorder stopped .*over_budget=[1-9]", rec_log), rec_log[-2000:]
