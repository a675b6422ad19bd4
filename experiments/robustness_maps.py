"""The robustness maps of docs/REPRODUCTION.md ("Where the claim holds"), drawn from sweep
directories that `phalanx sweep` filled, with the theory's line where there is one.

    phalanx sweep delay_vs_gain --out runs/delay && phalanx sweep skew_vs_jitter --out runs/skew ...
    python experiments/robustness_maps.py --delay runs/delay --skew runs/skew --loss runs/loss --out docs/maps

Each map is the final shape error (the bias map: the wander after settling), the median and the
worst over seeds, with the report's 20 mm band as a contour. Theory lines from the linearised
law (phalanx.core.stability): the delay map gets kappa*(tau) for the base scenario's fastest
mode; the rate map kappa* at the slowest rate a spread allows and at the fleet's rate; the
fleet-size map the largest delay each lattice's fastest mode tolerates at the sweep's gain.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from phalanx.analysis import maps
from phalanx.api import overrides_to_sets
from phalanx.core.stability import delay_margin_g, delay_margin_gain, gradient_modes
from phalanx.scenario.load import load_scenario
from phalanx.sweep.spec import parse_sweep
from phalanx.sweep.table import Table, grid, median, metric_value, read_table, worst

METRIC = "final_shape_error_m"
BAND_M = 0.02


def base_scenario(directory: Path, **overrides):
    sweep = parse_sweep((directory / "sweep.toml").read_text(), str(directory / "sweep.toml"))
    return load_scenario(sweep.scenario_source, overrides_to_sets({**sweep.fixed, **overrides}))


def lambda_max(scn) -> float:
    return float(gradient_modes(scn.edge_index(), scn.shape_positions()).max())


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


def draw_bursty(directory: Path, out: Path) -> Path:
    """Bursty scan loss against range noise, the x axis as the share of scans lost:
    ``burst_enter / (burst_enter + burst_exit)`` (the Gilbert-Elliott chain's time in the bad state)."""
    x, y = "network.scan.burst_enter", "world.lidar.noise_fraction"
    g = grid(read_table(directory), x, y, METRIC)
    exit_p = base_scenario(directory).network.scan.burst_exit
    shares = [round(enter / (enter + exit_p), 3) for enter in g.x]
    fig = maps.map_figure(
        shares,
        g.y,
        g.median,
        g.worst,
        x_label="share of scans lost, in bursts (Gilbert-Elliott)",
        y_label=y,
        metric=METRIC,
        threshold=BAND_M,
    )
    return maps.save(fig, out / "loss_bursty_vs_noise.png", dpi=70)


def draw_rates(directory: Path, out: Path) -> Path:
    """Rate spread against kappa, with kappa* (no delay) at the slowest rate the spread allows
    and at the fleet's own rate."""
    x, y = "randomize.rate_spread_hz", "gains.kappa"
    g = grid(read_table(directory), x, y, METRIC)
    scn = base_scenario(directory)
    lam, rate = lambda_max(scn), scn.agent.rate_hz
    spreads = np.linspace(min(g.x), max(g.x), 200)
    slowest = delay_margin_g(0) * (rate - spreads) / lam
    lines = [
        (spreads, slowest, "margin of a fleet all at the slowest rate"),
        (spreads, np.full_like(spreads, delay_margin_g(0) * rate / lam), f"margin at {rate:g} Hz"),
    ]
    for spread in g.x:
        print(
            f"  spread {spread:g} Hz: rates {rate - spread:g}-{rate + spread:g} Hz, "
            f"kappa* at the slowest {float(delay_margin_g(0)) * (rate - spread) / lam:.2f} 1/s"
        )
    label = f"rate spread [Hz] (rates {rate:g} +- this)"
    fig = maps.map_figure(
        g.x, g.y, g.median, g.worst, x_label=label, y_label=y, metric=METRIC, lines=lines, threshold=BAND_M
    )
    return maps.save(fig, out / "rate_spread_vs_gain.png", dpi=70)


def draw_bias(directory: Path, out: Path) -> Path:
    """Bias magnitude against c with the estimators on, and a row for them off (where c does
    nothing): the wander after settling, median and worst over seeds."""
    table = read_table(directory)
    metric = "wander_m"
    rows = table.ok()
    mode, bias, c = "estimators.mode", "robots.1.range_bias_m", "gains.c"
    xs = sorted({r[bias] for r in rows})
    cs = sorted({r[c] for r in rows})
    ys = ["off", *[f"c = {v:.3g}" for v in cs]]
    med = np.full((len(ys), len(xs)), np.nan)
    bad = np.full((len(ys), len(xs)), np.nan)

    def pick(r, iy):
        return r[mode] == "off" if iy == 0 else r[mode] == "auto" and r[c] == cs[iy - 1]

    for iy in range(len(ys)):
        for ix, xv in enumerate(xs):
            vals = np.array([metric_value(r, metric) for r in rows if r[bias] == xv and pick(r, iy)])
            if len(vals):
                med[iy, ix], bad[iy, ix] = median(vals), worst(vals, metric)
        print(
            f"  {ys[iy]:>10}: " + ", ".join(f"{1e3 * m:.1f} ({1e3 * w:.1f})" for m, w in zip(med[iy], bad[iy])) + " mm"
        )
    labels = [f"{1e3 * v:g} mm" for v in xs]
    fig = maps.map_figure(
        labels,
        ys,
        med,
        bad,
        x_label="bias magnitude (robot 1's; the others -1, 0.5, -0.3 x)",
        y_label="estimators",
        metric=metric,
    )
    return maps.save(fig, out / "bias_vs_estimator_gain.png", dpi=70)


def draw_fleet(directory: Path, out: Path) -> Path:
    """Lattice size against scan delay, with the largest delay each lattice's fastest mode
    tolerates at the sweep's gain (a delay rounds to whole ticks, as on the delay map)."""
    x, y = "formation.robots", "network.scan.delay_s"
    table: Table = read_table(directory)
    g = grid(table, x, y, METRIC)
    first = base_scenario(directory, **{x: g.x[0]})
    kappa, period = first.gains.kappa, 1.0 / first.agent.rate_hz
    tolerated = []
    for n in g.x:
        lam = lambda_max(base_scenario(directory, **{x: n}))
        stable = [d for d in range(0, 50) if delay_margin_g(d) / (lam * period) >= kappa]
        d_max = max(stable) if stable else -1
        tolerated.append((d_max + 0.5) * period)  # the delays that round to a stable tick count
        print(f"  {n} robots: lambda_max {lam:.3f}, stable up to {d_max} ticks of delay at kappa {kappa:g}")
    # one column per lattice (evenly spaced, labelled by size), the line through their centres
    lines = [(list(map(float, range(len(g.x)))), tolerated, f"largest delay, linearised (kappa {kappa:g})")]
    sizes = [f"{n} robots" for n in g.x]
    fig = maps.map_figure(
        sizes, g.y, g.median, g.worst, x_label=x, y_label=y, metric=METRIC, lines=lines, threshold=BAND_M
    )
    return maps.save(fig, out / "fleet_size_delay.png", dpi=70)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delay", type=Path, help="directory of the delay_vs_gain sweep")
    parser.add_argument("--skew", type=Path, help="directory of the skew_vs_jitter sweep")
    parser.add_argument("--loss", type=Path, help="directory of the loss_vs_noise sweep")
    parser.add_argument("--bursty", type=Path, help="directory of the loss_bursty_vs_noise sweep")
    parser.add_argument("--rates", type=Path, help="directory of the rate_spread_vs_gain sweep")
    parser.add_argument("--bias", type=Path, help="directory of the bias_vs_estimator_gain sweep")
    parser.add_argument("--fleet", type=Path, help="directory of the fleet_size_delay sweep")
    parser.add_argument("--out", type=Path, default=Path("docs/maps"))
    args = parser.parse_args()
    if args.delay:
        print(draw(args.delay, "network.scan.delay_s", "gains.kappa", args.out, "delay_vs_gain", with_margin=True))
    if args.skew:
        print(draw(args.skew, "randomize.clock_skew", "randomize.clock_jitter_s", args.out, "skew_vs_jitter"))
    if args.loss:
        print(draw(args.loss, "network.scan.loss", "world.lidar.noise_fraction", args.out, "loss_vs_noise"))
    if args.bursty:
        print(draw_bursty(args.bursty, args.out))
    if args.rates:
        print(draw_rates(args.rates, args.out))
    if args.bias:
        print(draw_bias(args.bias, args.out))
    if args.fleet:
        print(draw_fleet(args.fleet, args.out))


if __name__ == "__main__":
    main()
