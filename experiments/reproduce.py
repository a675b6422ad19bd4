"""The paper's experiments over several seeds: what Phalanx measures, as a table.

    python experiments/reproduce.py [--seeds 5] [--sensor lidar|ideal]

Each row runs one shipped example lock-stepped (seeds 1..N, everything else as shipped, plus
the named overrides) and reports the median and the worst value over the seeds.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from phalanx.analysis.report import compute_report, report_to_json
from phalanx.recording import read_recording
from phalanx.scenario import load_scenario
from phalanx.sim.lockstep import run_lockstep

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

EXPERIMENTS = [
    ("calibrated, start within 2 cm", "paper_static_calibrated.toml", []),
    ("calibrated, start within 10 cm", "paper_static_calibrated.toml", ["randomize.position_spread_m=0.1"]),
    ("calibrated, no friction compensation", "paper_static_calibrated.toml", ["agent.friction_compensation_m_s=0"]),
    ("uncalibrated (300 s)", "paper_static_uncalibrated.toml", []),
    ("uncalibrated, no friction compensation", "paper_static_uncalibrated.toml", ["agent.friction_compensation_m_s=0"]),
    ("office drive (calibrated)", "paper_office_motion.toml", []),
]


def one(name: str, overrides: list[str], seed: int, sensor: str, tmp: Path) -> dict:
    scn = load_scenario(EXAMPLES / name, overrides + [f"seed={seed}", f"sensor={sensor}"])
    out = tmp / f"{Path(name).stem}-{seed}.mcap"
    run_lockstep(scn, None, out)
    rec = read_recording(out)
    rep = json.loads(report_to_json(compute_report(rec)))
    centroid = rec.truth.positions.mean(axis=1)
    late = centroid[np.searchsorted(rec.truth.t, 30.0):]
    mu_err = [abs(e["mu_hat_m"] - e["mu_true_m"]) for e in rep["edges"] if e["mu_hat_m"] is not None]
    return dict(
        settle=rep["settling_time_s"],
        drift=rep["centroid_drift_m"],
        wander=float(np.linalg.norm(late - late[0], axis=1).max()),
        total=float(np.linalg.norm(centroid[-1] - centroid[0])),
        shape=rep["final_shape_error_m"],
        mu=max(mu_err) if mu_err else None,
    )


def fmt(values, scale=1.0, unit=""):
    vals = [v for v in values if v is not None]
    if not vals:
        return "n/a"
    never = len(values) - len(vals)
    text = f"{np.median(vals) * scale:.3g} ({max(vals) * scale:.3g}){unit}"
    return text + (f" [{never} never]" if never else "")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--sensor", default="lidar", choices=["lidar", "ideal"])
    args = ap.parse_args()
    print(f"median (worst) over seeds 1..{args.seeds}, sensor {args.sensor}")
    print(f"{'experiment':40s} {'settle [s]':>13s} {'drift* [cm]':>12s} {'wander** [cm]':>13s} {'total [cm]':>12s} {'shape [mm]':>12s} {'|muhat-mu| [mm]':>16s}")
    with tempfile.TemporaryDirectory() as d:
        for label, name, overrides in EXPERIMENTS:
            rows = [one(name, overrides, s, args.sensor, Path(d)) for s in range(1, args.seeds + 1)]
            col = lambda k: [r[k] for r in rows]  # noqa: E731
            print(f"{label:40s} {fmt(col('settle')):>13s} {fmt(col('drift'), 100):>12s} {fmt(col('wander'), 100):>13s} "
                  f"{fmt(col('total'), 100):>12s} {fmt(col('shape'), 1000):>12s} {fmt(col('mu'), 1000):>16s}")
    print("* centroid displacement from settling to the end; ** largest centroid displacement after t = 30 s")


if __name__ == "__main__":
    main()
