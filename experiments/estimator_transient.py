"""How far the paper's square moves while its bias estimators converge, and what would change it.

Runs the law of DESIGN.md centrally (exact relative positions, biased ranges, no noise, no
friction) on the paper's square with Phalanx's estimator assignment, from starts that are off
the desired shape by up to 0, 2 and 10 cm per coordinate, with biases uniform(+-3 mm) per
robot. Prints the centroid's displacement after 120 s and the largest |muhat - mu| at the end,
for the paper's estimator and for variants that are not Phalanx's:

- ``c = 3``: a faster estimator than the paper's c = 1;
- ``start at 3 s``: estimators held at zero for the first 3 s;
- ``band 10 mm`` / ``band 5 mm``: an estimator learns only while its edge's error
  ``rho - d`` is within the band (a bias-sized error), and holds otherwise.

    python experiments/estimator_transient.py        # about 80 s
"""

from __future__ import annotations

import numpy as np
from pure_law import biased_edges

from phalanx.core import assignment, control, graph, shapes

DT = 0.05
DURATION_S = 120.0
SEEDS = range(1, 8)
VARIANTS = {  # name: (c [1/s], start [s], band [m])
    "paper (c = 1)": (1.0, 0.0, np.inf),
    "c = 3": (3.0, 0.0, np.inf),
    "start at 3 s": (1.0, 3.0, np.inf),
    "band 10 mm": (1.0, 0.0, 0.010),
    "band 5 mm": (1.0, 0.0, 0.005),
}


def run(shape, est, spread: float, seed: int, c: float, start_s: float, band: float) -> tuple[float, float]:
    """Centroid displacement [m] and max |muhat - mu| [m] after :data:`DURATION_S`."""
    rng = np.random.default_rng(seed)
    e = shape.edges
    bias = rng.uniform(-0.003, 0.003, shape.n)
    p = shape.positions + rng.uniform(-spread, spread, shape.positions.shape)
    b = biased_edges(e, est, bias)
    start = p.mean(axis=0)
    mu = np.zeros(len(e))
    for n in range(int(DURATION_S / DT)):
        u = control.stacked_velocity(e, p, shape.distances, range_offsets=b.offsets, muhat=mu, estimator=b.estimator)
        if n * DT >= start_s:
            reading = graph.edge_lengths(e, p) + b.reading_offset
            learn = np.abs(reading - shape.distances) < band
            mu[learn] = control.estimator_step(mu[learn], reading[learn], shape.distances[learn], 1.0, c, DT)
        p = p + DT * u
    return float(np.linalg.norm(p.mean(axis=0) - start)), float(np.max(np.abs(mu - b.mu_true)))


def main() -> None:
    s = shapes.square()
    est = assignment.auto_assignment(s.edges, s.positions)
    print(
        f"paper square, pure law, kappa = 1, biases uniform(+-3 mm), {DURATION_S:g} s, "
        f"median (worst) over seeds {SEEDS.start}..{SEEDS.stop - 1}"
    )
    print(f"{'estimators':16s} {'start within':>12s} {'centroid moved [cm]':>20s} {'|muhat - mu| [mm]':>18s}")
    for spread in (0.0, 0.02, 0.10):
        for name, (c, start_s, band) in VARIANTS.items():
            r = np.array([run(s, est, spread, seed, c, start_s, band) for seed in SEEDS])
            moved, mu_err = r[:, 0] * 100, r[:, 1] * 1000
            print(
                f"{name:16s} {spread * 100:9.0f} cm {np.median(moved):11.2f} ({moved.max():5.2f})"
                f" {np.median(mu_err):9.2f} ({mu_err.max():5.2f})"
            )


if __name__ == "__main__":
    main()
