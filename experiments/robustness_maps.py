"""The robustness maps of docs/REPRODUCTION.md ("Where the claim holds"), drawn from sweep
directories that `phalanx sweep` filled, with the theory's line where there is one.

    phalanx sweep delay_vs_gain --out runs/delay && phalanx sweep skew_vs_jitter --out runs/skew ...
    python experiments/robustness_maps.py --delay runs/delay --skew runs/skew --loss runs/loss --out docs/maps

Each map is the final shape error, the median and the worst over seeds, with the report's 20 mm
band as a contour. The delay map also gets the linearised delay margin of the gradient law at
the scenario's rate (phalanx.core.stability): kappa*(tau) for the base scenario's fastest mode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from phalanx.analysis import maps
from phalanx.api import overrides_to_sets
from phalanx.core.stability import delay_margin_gain, gradient_modes
from phalanx.scenario.load import load_scenario
from phalanx.sweep.spec import parse_sweep
from phalanx.sweep.table import grid, read_table

METRIC = "final_shape_error_m"
BAND_M = 0.02


def base_scenario(directory: Path):
    sweep = parse_sweep((directory / "sweep.toml").read_text(), str(directory / "sweep.toml"))
    return load_scenario(sweep.scenario_source, overrides_to_sets(sweep.fixed))


def draw(directory: Path, x: str, y: str, out: Path, name: str, with_margin: bool = False) -> Path:
    table = read_table(directory)
    g = grid(table, x, y, METRIC)
    lines = []
    if with_margin:
        scn = base_scenario(directory)
        lam = float(gradient_modes(scn.edge_index(), scn.shape_positions()).max())
        taus = np.linspace(min(g.x), max(g.x), 400)
        lines.append((taus, delay_margin_gain(taus, scn.agent.rate_hz, lam), "linearised margin"))
        print(f"{name}: fastest mode lambda_max = {lam:.3f}, rate {scn.agent.rate_hz:g} Hz")
        for tau in sorted(set(g.x)):
            print(f"  delay {tau:.3f} s: kappa* = {float(delay_margin_gain(tau, scn.agent.rate_hz, lam)):.3f} 1/s")
    fig = maps.map_figure(
        g.x, g.y, g.median, g.worst, x_label=x, y_label=y, metric=METRIC, lines=lines, threshold=BAND_M
    )
    return maps.save(fig, out / f"{name}.png", dpi=70)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delay", type=Path, help="directory of the delay_vs_gain sweep")
    parser.add_argument("--skew", type=Path, help="directory of the skew_vs_jitter sweep")
    parser.add_argument("--loss", type=Path, help="directory of the loss_vs_noise sweep")
    parser.add_argument("--bursty", type=Path, help="directory of the loss_bursty_vs_noise sweep")
    parser.add_argument("--out", type=Path, default=Path("docs/maps"))
    args = parser.parse_args()
    if args.delay:
        print(draw(args.delay, "network.scan.delay_s", "gains.kappa", args.out, "delay_vs_gain", with_margin=True))
    if args.skew:
        print(draw(args.skew, "randomize.clock_skew", "randomize.clock_jitter_s", args.out, "skew_vs_jitter"))
    if args.loss:
        print(draw(args.loss, "network.scan.loss", "world.lidar.noise_fraction", args.out, "loss_vs_noise"))
    if args.bursty:
        print(
            draw(
                args.bursty, "network.scan.burst_enter", "world.lidar.noise_fraction", args.out, "loss_bursty_vs_noise"
            )
        )


if __name__ == "__main__":
    main()
