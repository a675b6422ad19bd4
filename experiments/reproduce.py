"""The paper's experiments over several seeds: what Phalanx measures, as tables.

    python experiments/reproduce.py [--part biases|spikes|bases|base-sweep|paper|regime|friction|phase|motion|all]
                                    [--seeds 5] [--jobs 1] [--duration 300]

Every row runs a shipped example (or a lattice) lock-stepped for seeds 1..N, everything else
as shipped plus the row's overrides, and gives the median and the worst value over the seeds.

- ``biases``: how the uncalibrated example's biases were chosen (the pure law's drift is linear
  in them).
- ``spikes``: the paper profile's readings on the square held still, against the true distances:
  the spikes' mean per robot and neighbour at three chances of a chassis hit, and the pure law's
  drift with those means as its only error.
- ``bases``: the paper's robots on the PI base and on the dead-zone base, each profile,
  uncalibrated, calibrated and with zero biases (seeds 1-5, 300 s).
- ``base-sweep``: the paper profile on the PI base with its integral gain and the floor's kinetic
  friction moved (``--duration`` seconds per run).
- ``paper``: the paper's static square with both robot profiles side by side: ``paper`` (the
  paper's robots as built: ranges as the scanner gives them, spikes included, plain velocity
  commands through the 1.5 cm/s floor friction) and ``phalanx`` (robust perception, pulse-width
  friction compensation), uncalibrated and calibrated, 300 s each, the paper profile also on a
  floor with stiction (kinetic threshold 0.5 cm/s); then the other shipped runs.
- ``regime``: the paper profile in the regime the paper describes (a steady control signal
  nearer the friction threshold than zero): the example's biases, then robot 4's raised with
  mu_1 kept at 6 mm; uncalibrated and calibrated.
- ``friction``: the compensator against the pure law (experiments/pure_law.py): drift speed with
  an ideal noise-free sensor through the paper's dead-zone, and the calibrated estimates on the
  square and on lattices of 9 and 16, with the ideal sensor and with the LIDAR.
- ``phase``: the uncalibrated square's drift per seed, with the clock skews as drawn and moved
  away from zero (a robot ticking at the world's own rate samples its neighbours' pulses at a
  fixed phase).
- ``motion``: calibration while the formation moves (ideal noise-free sensor, no friction, so
  that only the law is measured): the estimates' error after calibrating during a steady
  translation or rotation.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from pure_law import drift_velocity, offsets_drift_velocity

from phalanx.analysis.report import compute_report, shape_errors
from phalanx.core import shapes
from phalanx.recording import read_recording
from phalanx.scenario.load import load_scenario
from phalanx.sim.lockstep import run_lockstep

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
UNCAL = "paper_static_uncalibrated.toml"
CAL = "paper_static_calibrated.toml"
PAPER = ["agent.profile='paper'"]
LONG = ["duration_s=300"]
NO_BIAS = [f"robots.{i}.range_bias_m=0" for i in range(1, 5)]
DEADZONE = ["world.base='deadzone'", "world.friction_kinetic_m_s=0.015"]  # the open-loop base, no stiction
OPEN_LOOP = DEADZONE + ["world.physics_rate_hz=100", "world.lidar.outlier_probability=0.02"]
"""The world the paper, regime, friction, phase and motion parts were measured in (docs/REPRODUCTION.md
sections 3-7): the dead-zone base at 100 Hz and chassis spikes at 2 % per beam, the examples' base,
rate and spikes before the PI base and the spikes' measurement (the spikes part)."""
STICTION = DEADZONE[:1] + ["world.friction_kinetic_m_s=0.005"]  # a moving robot keeps moving down to 0.5 cm/s
IDEAL = ["sensor='ideal'", "world.lidar.noise_fraction=0", "world.lidar.noise_floor_m=0"]

PAPER_ROWS = [
    ("paper profile, uncalibrated", UNCAL, PAPER),
    ("paper profile, uncalibrated, zero biases", UNCAL, PAPER + NO_BIAS),
    ("paper profile, calibrated", CAL, PAPER + LONG),
    ("paper profile, uncalibrated, stiction", UNCAL, PAPER + STICTION),
    ("paper profile, calibrated, stiction", CAL, PAPER + LONG + STICTION),
    ("phalanx profile, uncalibrated", UNCAL, []),
    ("phalanx profile, calibrated", CAL, LONG),
    ("phalanx, calibrated, start within 10 cm", CAL, ["randomize.position_spread_m=0.1"]),
    ("phalanx, office drive (calibrated)", "paper_office_motion.toml", []),
]


def lattice(tmp: Path, robots: int, sensor: str, duration_s: float, guess_error_m: float = 0.05) -> Path:
    """A lattice scenario file of ``robots`` robots (1 m spacing, starts within 2 cm).

    ``guess_error_m`` [m] the spread of each robot's a-priori guess of its neighbours: with the
    default 0.1 per coordinate a guess is farther than the 0.3 m association gate for about 1 %
    of (robot, neighbour) pairs, which perception then finds in its widening re-acquisition gate
    (a 16-robot lattice has 76 pairs); 0.05 keeps every guess inside the gate.
    """
    path = tmp / f"lattice{robots}-{sensor}-{guess_error_m:g}.toml"
    path.write_text(
        "\n".join(
            [
                'fleet = "lattice"',
                f"duration_s = {duration_s}",
                f'sensor = "{sensor}"',
                "[formation]",
                'shape = "lattice"',
                f"robots = {robots}",
                "[randomize]",
                "position_spread_m = 0.02",
                f"guess_error_m = {guess_error_m}",
            ]
        )
    )
    return path


def run(path: Path, overrides: list[str], seed: int, tmp: Path) -> dict:
    """One lock-step run and what the tables need from its report and truth."""
    scn = load_scenario(path, overrides + [f"seed={seed}"])
    out = tmp / f"{path.stem}-{seed}.mcap"
    run_lockstep(scn, None, out)
    rec = read_recording(out)
    rep = compute_report(rec)
    out.unlink()
    t, c = rec.truth.t, rec.truth.centroids
    late = c[np.searchsorted(t, 30.0) :]
    shape_err = np.abs(shape_errors(rec))
    mu_err = [abs(e.mu_error_m) for e in rep.edges if e.mu_error_m is not None]
    mu_final = [abs(e.mu_error_final_m) for e in rep.edges if e.mu_error_final_m is not None]
    moved = c[-1] - c[0]
    pure = drift_velocity(shapes.square(), np.array([r.range_bias_m for r in scn.robots])) if scn.n == 4 else None
    turn = math.radians(scn.world.formation_rotation_deg)
    mu_std = [e.mu_hat_std_m for e in rep.edges if e.mu_hat_std_m is not None]
    i100 = np.searchsorted(t, 100.0)
    threshold = scn.world.friction_deadzone_m_s
    over = [
        float(np.mean(np.hypot(cmd.vx, cmd.vy)[cmd.t > 30.0] >= threshold))
        for cmd in rec.commands.values()
        if (cmd.t > 30.0).any()
    ]
    steps = np.diff(rec.truth.positions[np.searchsorted(t, 30.0) :], axis=0)
    return dict(
        over_least=min(over) if over else None,
        over_most=max(over) if over else None,
        path=float(np.linalg.norm(steps, axis=2).sum(axis=0).mean()) if len(steps) else None,
        settle=rep.settling_time_s,
        drift=rep.centroid_drift_m,
        wander=float(np.linalg.norm(late - late[0], axis=1).max()),
        total=float(np.linalg.norm(c[-1] - c[0])),
        speed=float(np.linalg.norm(c[-1] - c[i100]) / (t[-1] - t[i100])) if i100 < len(t) - 1 else None,
        shape=float(np.median(shape_err[t >= 30.0].max(axis=1))) if (t >= 30.0).any() else rep.final_shape_error_m,
        mu=max(mu_err) if mu_err else None,
        mu_final=max(mu_final) if mu_final else None,
        angle=_angle_deg(moved, pure, turn) if pure is not None and np.linalg.norm(pure) > 1e-9 else None,
        pure=float(np.linalg.norm(pure)) if pure is not None else None,
        jitter=max(mu_std) if mu_std else None,
    )


def _angle_deg(moved: np.ndarray, pure_shape: np.ndarray, turn_rad: float) -> float:
    """The angle [deg] between the centroid's displacement (2,) [m; world frame] and the pure law's
    drift (2,) [m/s; shape frame], the shape frame turned by ``turn_rad`` in the world."""
    c, s_ = math.cos(turn_rad), math.sin(turn_rad)
    pure = np.array([c * pure_shape[0] - s_ * pure_shape[1], s_ * pure_shape[0] + c * pure_shape[1]])
    cos = float(moved @ pure / (np.linalg.norm(moved) * np.linalg.norm(pure) + 1e-300))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def run_many(jobs: list[tuple[Path, list[str], int]], tmp: Path, workers: int, measure=run) -> list[dict]:
    """``measure`` (:func:`run`) for each ``(path, overrides, seed)``, on ``workers`` processes (1: in this one)."""
    if workers <= 1:
        return [measure(path, overrides, seed, tmp) for path, overrides, seed in jobs]
    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(measure, path, overrides, seed, tmp) for path, overrides, seed in jobs]
        return [f.result() for f in futures]


def fmt(values, scale=1.0):
    vals = [v for v in values if v is not None]
    if not vals:
        return "n/a"
    never = len(values) - len(vals)
    text = f"{np.median(vals) * scale:.3g} ({max(vals) * scale:.3g})"
    return text + (f" [{never} never]" if never else "")


def biases_part(seeds: range, tmp: Path) -> None:
    """How the uncalibrated example's biases were chosen: the pure law's drift is linear in them."""
    square = shapes.square()
    scn = load_scenario(EXAMPLES / UNCAL)
    bias = np.array([r.range_bias_m for r in scn.robots])
    unit = 1e-3
    M = np.column_stack([drift_velocity(square, unit * np.eye(4)[i]) / unit for i in range(4)])
    print("Pure law on the paper's square (kappa = 1, no estimators, exact geometry): steady drift velocity")
    print("[m/s; shape frame] per metre of bias of each robot (columns robots 1-4):")
    for row, name in zip(M, ("vx", "vy")):
        print(f"  {name}: " + "  ".join(f"{v:+.4f}" for v in row))
    mu_12 = bias[0] - bias[1]
    v = drift_velocity(square, bias)
    print(
        f"the example's biases {', '.join(f'{b * 1000:g}' for b in bias)} mm: mu_1 = b1 - b2 = {mu_12 * 1000:g} mm, "
        f"drift {np.linalg.norm(v) * 1000:.3f} mm/s (linear map: {np.linalg.norm(M @ bias) * 1000:.3f} mm/s), "
        f"{np.linalg.norm(v) * 300:.3f} m in 300 s"
    )


def paper_part(seeds: range, tmp: Path) -> None:
    print(
        f"The paper's square, both robot profiles: median (worst) over seeds {seeds.start}..{seeds.stop - 1}, LIDAR, "
        "1.5 cm/s floor friction, 0.2 % range noise"
    )
    print(
        f"{'experiment':42s} {'settle [s]':>12s} {'drift* [cm]':>13s} {'wander** [cm]':>14s} {'total [cm]':>13s} "
        f"{'shape*** [mm]':>14s} {'|muhat-mu| [mm]':>16s}"
    )
    for label, name, overrides in PAPER_ROWS:
        rows = [run(EXAMPLES / name, OPEN_LOOP + overrides, s, tmp) for s in seeds]
        col = lambda k, rows=rows: [r[k] for r in rows]  # noqa: E731
        print(
            f"{label:42s} {fmt(col('settle')):>12s} {fmt(col('drift'), 100):>13s} {fmt(col('wander'), 100):>14s} "
            f"{fmt(col('total'), 100):>13s} {fmt(col('shape'), 1000):>14s} {fmt(col('mu'), 1000):>16s}"
        )
    print(
        "* centroid motion from settling to the end, net of the commanded motion; ** largest centroid displacement "
        "after t = 30 s;\n*** median over time (t > 30 s) of the largest true distance error; static runs last "
        "300 s, the 10 cm start and the office drive 120 s"
    )


def friction_part(seeds: range, tmp: Path) -> None:
    square = shapes.square()
    scn = load_scenario(EXAMPLES / UNCAL)
    bias = np.array([r.range_bias_m for r in scn.robots])
    pure = float(np.linalg.norm(drift_velocity(square, bias)))
    print("Friction compensation against the pure law (1.5 cm/s dead-zone unless said)")
    print(f"pure law (exact geometry, no friction), the uncalibrated example's biases: drift {pure * 1000:.3f} mm/s")
    for label, extra in (
        ("ideal noise-free sensor, dead-zone, compensated", []),
        ("ideal noise-free sensor, no dead-zone", ["world.friction_deadzone_m_s=0"]),
    ):
        speeds = [run(EXAMPLES / UNCAL, OPEN_LOOP + IDEAL + extra, s, tmp)["speed"] for s in seeds]
        ratio = np.array(speeds) / pure
        print(
            f"  {label:50s} drift / pure law: median {np.median(ratio):.4f}, range {ratio.min():.4f}-{ratio.max():.4f}"
        )
    print(
        "calibrated |muhat - mu| (estimates averaged over the last 30 s; their jitter: largest std over the same "
        "30 s), max over edges, median (worst) over seeds"
    )
    print(f"{'run':58s} {'|muhat-mu| [mm]':>16s} {'jitter [mm]':>14s} {'shape*** [mm]':>14s}")
    cases = [
        ("square, ideal noise-free, 300 s", EXAMPLES / CAL, IDEAL + LONG, seeds),
        (
            "square, ideal noise-free, no dead-zone, 300 s",
            EXAMPLES / CAL,
            IDEAL + LONG + ["world.friction_deadzone_m_s=0"],
            seeds,
        ),
        ("lattice 9, ideal noise-free, 300 s", lattice(tmp, 9, "ideal", 300.0), IDEAL[1:], seeds),
        ("lattice 16, ideal noise-free, 300 s", lattice(tmp, 16, "ideal", 300.0), IDEAL[1:], seeds),
        ("square, LIDAR, 120 s", EXAMPLES / CAL, [], seeds),
        ("lattice 16, LIDAR, 120 s", lattice(tmp, 16, "lidar", 120.0), [], seeds),
        ("lattice 16, LIDAR, 120 s, guesses of 0.1 m", lattice(tmp, 16, "lidar", 120.0, 0.1), [], seeds),
    ]
    for label, path, overrides, ss in cases:
        rows = [run(path, OPEN_LOOP + overrides, s, tmp) for s in ss]
        label = f"{label} (seeds {ss.start}..{ss.stop - 1})"
        print(
            f"{label:58s} {fmt([r['mu'] for r in rows], 1000):>16s} {fmt([r['jitter'] for r in rows], 1000):>14s} "
            f"{fmt([r['shape'] for r in rows], 1000):>14s}"
        )


COMPENSATOR = ["agent.friction_compensation_m_s=0.015"]  # the pulse-width compensator at the breakaway

BASES = [
    ("PI base, paper profile", PAPER, ("uncalibrated", "calibrated", "zero biases")),
    ("PI base, phalanx profile (the base's loop)", [], ("calibrated", "uncalibrated")),
    ("dead-zone base, paper profile", PAPER + DEADZONE, ("uncalibrated", "calibrated", "zero biases")),
    ("dead-zone base, phalanx profile (compensator)", DEADZONE, ("calibrated", "uncalibrated")),
    ("PI base, phalanx profile + compensator", COMPENSATOR, ("calibrated", "uncalibrated")),
]
"""The bases part's rows: (label, overrides, runs); a run is the uncalibrated example, the same with
zero biases, or the calibrated example, each 300 s. The phalanx profile compensates friction by
default on the dead-zone base only (the PI base's own loop executes slow commands)."""

BASE_RUNS = {"uncalibrated": (UNCAL, []), "zero biases": (UNCAL, NO_BIAS), "calibrated": (CAL, LONG)}

SWEEP_KI_PER_S = (2.5, 10.0)
SWEEP_KINETIC_M_S = (0.005, 0.013)
BASE_SWEEP = [
    (
        f"ki {ki:g}/s, kinetic {kinetic * 100:g} cm/s",
        [f"world.pi.ki_per_s={ki}", f"world.friction_kinetic_m_s={kinetic}"],
    )
    for ki in SWEEP_KI_PER_S
    for kinetic in SWEEP_KINETIC_M_S
]
"""The base sweep's variants of the PI base (paper profile): the integral gain at half and twice the
examples' 5/s against the floor's kinetic friction at 0.5 and 1.3 cm/s (the examples' 1 cm/s; the
bases part's row is the centre), the breakaway (1.5 cm/s), kp (0.5) and the motor (0.1 s) kept."""


def _base_header() -> None:
    print(
        f"{'base, profile':46s} {'run':13s} {'moved [cm]':>12s} {'angle* [deg]':>13s} {'wander** [cm]':>14s} "
        f"{'rate***':>20s} {'|mu err| 30 s [mm]':>19s} {'|mu err| end [mm]':>18s}"
    )


def fmt_range(values) -> str:
    """Median (smallest-largest) of the values that are not None; n/a if none."""
    vals = [v for v in values if v is not None]
    return f"{np.median(vals):.3g} ({min(vals):.3g}-{max(vals):.3g})" if vals else "n/a"


def _base_row(label: str, run_label: str, rows: list[dict]) -> None:
    col = lambda k: [r[k] for r in rows]  # noqa: E731
    rate = [r["speed"] / r["pure"] if r["pure"] and r["speed"] is not None else None for r in rows]
    print(
        f"{label:46s} {run_label:13s} {fmt(col('total'), 100):>12s} {fmt(col('angle')):>13s} "
        f"{fmt(col('wander'), 100):>14s} {fmt_range(rate):>20s} {fmt(col('mu'), 1000):>19s} "
        f"{fmt(col('mu_final'), 1000):>18s}",
        flush=True,
    )


def _base_footer() -> None:
    print(
        "* between the centroid's displacement and the pure law's drift; ** largest centroid displacement after "
        "t = 30 s (the report's centroid_wander_m);\n*** centroid speed from t = 100 s to the end over the pure "
        "law's (3.317 mm/s; n/a at zero biases), median (slowest-fastest seed); |mu err|: max over edges, the estimate averaged over the last 30 s "
        "and its final value"
    )


def bases_part(seeds: range, tmp: Path, workers: int = 1) -> None:
    """The three bases side by side (issue: the paper's robots modelled): the paper profile on the
    dead-zone and on the PI base, and the compensated (phalanx) profile on both, 300 s each."""
    print(
        f"The paper's square on each base: median (worst) over seeds {seeds.start}..{seeds.stop - 1}, LIDAR, 300 s, "
        "the example's biases (mu_1 = 6 mm), 0.2 % range noise, chassis spikes at 0.2 % per beam"
    )
    _base_header()
    for label, overrides, runs in BASES:
        for run_label in runs:
            name, extra = BASE_RUNS[run_label]
            rows = run_many([(EXAMPLES / name, overrides + extra, s_) for s_ in seeds], tmp, workers)
            _base_row(label, run_label, rows)
    _base_footer()
    print("drift / pure law with the ideal noise-free sensor, uncalibrated, median (range) over the same seeds:")
    for label, overrides in (
        ("PI base, phalanx profile (the base's loop)", []),
        ("PI base, phalanx profile + compensator", COMPENSATOR),
        ("dead-zone base, phalanx profile (compensator)", DEADZONE),
    ):
        rows = run_many([(EXAMPLES / UNCAL, IDEAL + overrides, s_) for s_ in seeds], tmp, workers)
        print(f"  {label:46s} {fmt_range([r['speed'] / r['pure'] for r in rows])}", flush=True)


def base_sweep_part(seeds: range, tmp: Path, workers: int = 1, duration_s: float = 300.0) -> None:
    """The paper profile on the PI base with its integral gain and the floor's kinetic friction moved
    (BASE_SWEEP), each run ``duration_s`` [s] long (the uncalibrated rate is measured from t = 100 s)."""
    print(
        f"The paper profile on the PI base, its integral gain and the floor's kinetic friction moved: median (worst) "
        f"over seeds {seeds.start}..{seeds.stop - 1}, LIDAR, {duration_s:g} s"
    )
    _base_header()
    for label, overrides in BASE_SWEEP:
        for run_label in ("uncalibrated", "calibrated"):
            name, extra = BASE_RUNS[run_label]
            jobs = [(EXAMPLES / name, PAPER + overrides + extra + [f"duration_s={duration_s}"], s_) for s_ in seeds]
            rows = run_many(jobs, tmp, workers)
            _base_row(label, run_label, rows)
    _base_footer()


HELD = [
    "world.base='deadzone'",
    "world.friction_deadzone_m_s=0.9",
    "world.friction_kinetic_m_s=0.9",
    "randomize.position_spread_m=0",
    "duration_s=120",
]
"""The square held still on the desired shape (a floor that holds every command under 0.9 m/s), so that
every reading can be compared with the true distance."""

SPIKE_PROBABILITIES = (0.02, 0.002, 0.0)
"""The spikes part's chance that a beam crossing a neighbour's chassis hits it: the examples' before
the spikes were measured, the examples' now, none."""


def reading_offsets(path: Path, overrides: list[str], seed: int, tmp: Path) -> dict:
    """The mean error of every robot's reading of every neighbour on the held-still square (zero biases).

    Returns ``offsets`` (m, 2) [m] (what the tail and the head of each edge add to their reading
    on average), ``spiked`` the largest share of one robot's readings of one neighbour that are
    over 1 cm short, and ``drift`` [m/s] the speed of the pure law with these offsets as the only
    error (every robot controlling every edge).
    """
    scn = load_scenario(path, overrides + HELD + NO_BIAS + [f"seed={seed}"])
    out = tmp / f"held-{path.stem}-{seed}.mcap"
    run_lockstep(scn, None, out)
    rec = read_recording(out)
    out.unlink()
    truth = rec.truth.positions[-1]
    mean: dict[tuple[int, int], float] = {}
    spiked = 0.0
    for i, tel in rec.telemetry.items():
        for n, j in enumerate(tel.neighbors):
            r = tel.ranges[:, n]
            r = r[np.isfinite(r) & (tel.t > 2.0)]
            err = r - np.linalg.norm(truth[i - 1] - truth[j - 1])
            mean[(i, j)] = float(err.mean())
            spiked = max(spiked, float(np.mean(err < -0.01)))
    square = shapes.square()
    offsets = np.array([[mean[(a + 1, b + 1)], mean[(b + 1, a + 1)]] for a, b in square.edges])
    drift = float(np.linalg.norm(offsets_drift_velocity(square, offsets)))
    return dict(offsets=offsets, spiked=spiked, drift=drift)


def spikes_part(seeds: range, tmp: Path, workers: int = 1) -> None:
    """What the paper profile's readings add to the true distance on a square held still: per edge end,
    the spikes' mean is a bias of its own, and the pure law drifts with it as with the sensors'."""
    print(
        f"The paper profile's readings on the square held still (zero biases, 120 s): median (worst) over seeds "
        f"{seeds.start}..{seeds.stop - 1}"
    )
    print(
        f"{'chance a beam over a chassis hits it':38s} {'spiked readings* [%]':>21s} {'largest mean error** [mm]':>26s} "
        f"{'pure-law drift*** [cm in 300 s]':>32s}"
    )
    for p in SPIKE_PROBABILITIES:
        overrides = PAPER + [f"world.lidar.outlier_probability={p}"]
        rows = run_many([(EXAMPLES / UNCAL, overrides, s_) for s_ in seeds], tmp, workers, reading_offsets)
        largest = [float(np.abs(r["offsets"]).max()) for r in rows]
        print(
            f"{p:<38g} {fmt([r['spiked'] for r in rows], 100):>21s} {fmt(largest, 1000):>26s} "
            f"{fmt([r['drift'] for r in rows], 300 * 100):>32s}",
            flush=True,
        )
    print(
        "* the largest share, over robots and neighbours, of one robot's readings of one neighbour that are over 1 cm "
        "short;\n** the largest, over robots and neighbours, mean reading minus the true distance; *** the pure law's "
        "drift with these mean errors as the only error, over 300 s"
    )


REGIME_B4_M = 0.0135
"""Robot 4's bias in the regime part [m]: with mu_1 = 6 mm kept, the steady command nears the threshold."""


def regime_part(seeds: range, tmp: Path) -> None:
    """The paper-literal robots in the regime the paper describes: a steady control signal nearer
    the 1.5 cm/s threshold than zero (in the pure law every robot's steady command is the drift
    velocity), reached by raising robot 4's bias with mu_1 = b1 - b2 = 6 mm kept."""
    square = shapes.square()
    scn = load_scenario(EXAMPLES / UNCAL)
    threshold = scn.world.friction_deadzone_m_s
    example = np.array([r.range_bias_m for r in scn.robots])
    raised = example.copy()
    raised[3] = REGIME_B4_M
    print(
        "The paper's regime: steady command (the pure law's drift speed) against the 1.5 cm/s threshold; "
        "paper profile, LIDAR, 300 s, median (worst) over seeds"
    )
    for label, bias in (("the example's biases", example), ("robot 4's bias raised", raised)):
        pure = float(np.linalg.norm(drift_velocity(square, bias)))
        sets = [f"robots.{i + 1}.range_bias_m={b}" for i, b in enumerate(bias)]
        mm = ", ".join(f"{b * 1000:g}" for b in bias)
        print(
            f"{label} ({mm} mm; mu_1 = {(bias[0] - bias[1]) * 1000:g} mm): steady command {pure * 1000:.2f} mm/s "
            f"= {pure / threshold:.2f} of the threshold; pure law {pure * 300:.2f} m in 300 s"
        )
        for run_label, extra in (("uncalibrated", []), ("calibrated (estimators on)", ["estimators.mode='auto'"])):
            rows = [run(EXAMPLES / UNCAL, OPEN_LOOP + PAPER + sets + extra, s_, tmp) for s_ in seeds]
            print(
                f"  {run_label:28s} total {fmt([r['total'] for r in rows], 100)} cm, "
                f"wander** {fmt([r['wander'] for r in rows], 100)} cm, |muhat-mu| {fmt([r['mu'] for r in rows], 1000)} mm"
            )
            print(
                f"  {'':28s} commands at or over the threshold (t > 30 s): least robot "
                f"{fmt([r['over_least'] for r in rows], 100)} %, most {fmt([r['over_most'] for r in rows], 100)} %; "
                f"path per robot {fmt([r['path'] for r in rows], 100)} cm"
            )


def phase_part(seeds: range, tmp: Path) -> None:
    """The uncalibrated square's drift per seed (ideal noise-free sensor, dead-zone, compensated),
    as drawn and with every robot's clock skew moved at least 1 % away from zero."""
    square = shapes.square()
    scn = load_scenario(EXAMPLES / UNCAL)
    pure = float(np.linalg.norm(drift_velocity(square, np.array([r.range_bias_m for r in scn.robots]))))
    print("Drift / pure law per seed, ideal noise-free sensor through the dead-zone, compensated; clock skews of")
    print("robots 1-4 as drawn [%], then each skew under 1 % in size moved to +-1 % (its sign kept):")
    for s in seeds:
        drawn = load_scenario(EXAMPLES / UNCAL, IDEAL + [f"seed={s}"])
        skews = [r.clock_skew for r in drawn.robots]
        moved = [math.copysign(max(abs(k), 0.01), k) for k in skews]
        a = run(EXAMPLES / UNCAL, OPEN_LOOP + IDEAL, s, tmp)["speed"] / pure
        b = run(
            EXAMPLES / UNCAL, OPEN_LOOP + IDEAL + [f"robots.{i}.clock_skew={k}" for i, k in enumerate(moved, 1)], s, tmp
        )
        print(
            f"  seed {s}: skews {' '.join(f'{k * 100:+.2f}' for k in skews)}: {a:.4f};  "
            f"skews {' '.join(f'{k * 100:+.2f}' for k in moved)}: {b['speed'] / pure:.4f}"
        )


def motion_part(seeds: range, tmp: Path) -> None:
    print(
        "Calibration while moving: the calibrated square (ideal noise-free sensor, no dead-zone), commanded from "
        "t = 0 for 120 s;"
    )
    print("|muhat - mu| max over edges (estimates averaged over the last 30 s), median (worst) over seeds")
    base = IDEAL + ["world.friction_deadzone_m_s=0", "duration_s=120"]
    for label, script in (
        ("standing still", []),
        ("translating at 5 cm/s", ["script=[{action='translate', at_s=0.0, vx_m_s=0.05, vy_m_s=0.0}]"]),
        ("translating at 15 cm/s (office)", ["script=[{action='translate', at_s=0.0, vx_m_s=0.15, vy_m_s=0.0}]"]),
        ("rotating at 3 deg/s", ["script=[{action='rotate', at_s=0.0, omega_deg_s=3.0}]"]),
        ("rotating at 5 deg/s", ["script=[{action='rotate', at_s=0.0, omega_deg_s=5.0}]"]),
        ("rotating at 9 deg/s (office)", ["script=[{action='rotate', at_s=0.0, omega_deg_s=9.0}]"]),
    ):
        rows = [run(EXAMPLES / CAL, OPEN_LOOP + base + script, s, tmp) for s in seeds]
        print(f"  {label:32s} {fmt([r['mu'] for r in rows], 1000):>16s} mm")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--part",
        default="all",
        choices=["biases", "spikes", "bases", "base-sweep", "paper", "regime", "friction", "phase", "motion", "all"],
    )
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=1, help="runs at once, each in a process of its own (bases parts)")
    ap.add_argument("--duration", type=float, default=300.0, help="seconds per run of the base-sweep part (over 100)")
    args = ap.parse_args()
    seeds = range(1, args.seeds + 1)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for part, fn in (
            ("biases", biases_part),
            ("paper", paper_part),
            ("regime", regime_part),
            ("friction", friction_part),
            ("phase", phase_part),
            ("motion", motion_part),
        ):
            if args.part in (part, "all"):
                fn(seeds, tmp)
                print()
        for part, base_fn in (("spikes", spikes_part), ("bases", bases_part)):
            if args.part in (part, "all"):
                base_fn(seeds, tmp, args.jobs)
                print()
        if args.part in ("base-sweep", "all"):
            base_sweep_part(seeds, tmp, args.jobs, args.duration)


if __name__ == "__main__":
    main()
