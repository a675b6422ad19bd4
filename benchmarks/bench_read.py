"""Memory and time of reading a flooded recording: streamed ``read_recording`` vs loading it whole.

Writes a recording of the paper's fleet (truth at 20 Hz, world/meta, telemetry at 5 Hz for 4
robots, over ``--seconds`` of log time) plus ``--flood`` operator commands on ``op/2`` spread
over the same span, as a flooded run leaves it. Then, each in a fresh process, reads it with
``read_messages`` (everything decoded and held, as the reader did before streaming) and with
``read_recording`` (streamed, each key capped at ``max_per_key``), and prints the peak RSS and
the wall time of each.

    .venv/bin/python benchmarks/bench_read.py [FLOOD [SECONDS]]      # defaults: 500000 600
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from phalanx.recording import McapRecorder
from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import scenario_to_json
from phalanx.wire import keys
from phalanx.wire.messages import OperatorCommand, Telemetry, Truth, WorldMeta, pack_f32

_MEASURE = """
import json, resource, sys, time
from phalanx.recording import read_messages, read_recording
path, how = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
if how == "whole":
    n = len(read_messages(path).messages)
else:
    rec = read_recording(path)
    n = sum(len(s) for s in rec.operator.values()) + len(rec.truth) + sum(len(s) for s in rec.telemetry.values())
print(json.dumps({"kept": n, "s": time.perf_counter() - t0,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def write(path: Path, flood: int, seconds: float) -> int:
    scn = load_scenario(default_scenario_path(), [])
    fleet = scn.fleet
    n = scn.n
    z = pack_f32(np.zeros(2 * n))
    events = []
    for k in range(int(seconds * 20)):
        events.append(
            (k / 20, keys.truth(fleet), Truth(stamp=k / 20, positions=z, headings=pack_f32(np.zeros(n)), velocities=z))
        )
    for k in range(int(seconds * 5)):
        for r in scn.robots:
            z2 = pack_f32(np.zeros(2))
            events.append(
                (
                    k / 5,
                    keys.telemetry(fleet, r.id),
                    Telemetry(
                        robot=r.id,
                        seq=k,
                        stamp=k / 5,
                        tick_period=0.2,
                        compute_time=0.001,
                        scan_seq=k,
                        scan_age=0.01,
                        neighbors=[1, 2],
                        ranges=z2,
                        bearings=z2,
                        errors=z2,
                        muhat=z2,
                        estimates=[True, False],
                        tracked=[True, True],
                        scale=1.0,
                        vx=0.0,
                        vy=0.0,
                    ),
                )
            )
    z3 = pack_f32(np.zeros(3))
    for i in range(flood):
        events.append(
            (
                seconds * i / flood,
                keys.op(fleet, 2),
                OperatorCommand(
                    robot=2, seq=i + 1, neighbors=[1, 3, 4], sigma_translation=z3, sigma_rotation=z3, sigma_scaling=z3
                ),
            )
        )
    events.sort(key=lambda e: e[0])
    with McapRecorder(path, fleet) as rec:
        rec.write(
            keys.world_meta(fleet),
            WorldMeta(fleet=fleet, stamp=0.0, sensor=scn.sensor, scenario_json=scenario_to_json(scn)),
            0,
        )
        for t, key, msg in events:
            rec.write(key, msg, int(t * 1e9))
    return len(events) + 1


def main(flood: int = 500_000, seconds: float = 600.0) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="phalanx-bench-read-"))
    path = tmp / "flooded.mcap"
    t0 = time.perf_counter()
    # in a child too: the peak RSS a child reports starts from its parent's at the fork
    subprocess.run([sys.executable, __file__, "write", str(path), str(flood), str(seconds)], check=True)
    total = int((tmp / "count").read_text())
    print(
        f"wrote {total} messages ({flood} on op/2): {path.stat().st_size / 1e6:.1f} MB "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    for how in ("whole", "streamed"):
        out = subprocess.run(
            [sys.executable, "-c", _MEASURE, str(path), how], capture_output=True, text=True, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        name = "read_messages (whole)" if how == "whole" else "read_recording (streamed)"
        print(f"{name:28s} kept {r['kept']:>8d} messages  peak RSS {r['rss_mb']:7.1f} MB  {r['s']:6.1f} s")
    path.unlink()
    (tmp / "count").unlink()
    tmp.rmdir()


if __name__ == "__main__":
    if sys.argv[1:2] == ["write"]:
        out = Path(sys.argv[2])
        (out.parent / "count").write_text(str(write(out, int(sys.argv[3]), float(sys.argv[4]))))
    else:
        main(*(f(a) for f, a in zip((int, float), sys.argv[1:])))
