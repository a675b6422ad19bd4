"""Metrics of a recorded run, as data.

:func:`compute_report` turns a :class:`phalanx.recording.Recording` into a :class:`Report`
(msgspec Structs, so :func:`report_to_json` gives one JSON object); :func:`format_report` is
the human summary. The helper functions (``commanded_scale``, ``shape_errors``,
``true_discrepancy``, ...) return the time series the report and the figures are built from.

Conventions: edge ``k = (i, j)`` is (tail, head) as in the scenario; times are on the
recording's axis [s; world clock] (see :mod:`phalanx.recording.reader`); "the window" is the
last ``window_s`` seconds before the last truth sample.

Shape error: ``|D_k(t) - s(t) d_k|`` with ``D_k`` the TRUE distance from ground truth, ``d_k``
the desired distance at scale 1 and ``s(t)`` the scale the operator commanded at that time
(1 without operator commands). It, the commanded scale, lost neighbours, telemetry gaps and
ticks on time are the functions of :mod:`phalanx.analysis.health`, which ``phalanx up``'s status
and the cockpit call too (docs/ARCHITECTURE.md, "Health metrics").

True discrepancy ``mu_k``: the difference of the two ends' range readings at the true distance
``D``, with ``reading_r = D (1 + range_scale_error_r) + range_bias_m_r``: the estimating robot's
reading minus the other's; for an edge nobody estimates, and for an edge estimated at both ends
(redundant edges), tail minus head.

An end that estimates an edge settles at ``muhat = rho - s d`` (its own reading minus the
desired distance). With one estimator, the other end holds its reading at ``s d``, so the
estimate tends to ``mu_k``. With two, each end's estimate is its own reading's offset from
``s d`` (neither tends to ``mu_k`` or ``-mu_k`` alone: it depends on where the rest of the
formation holds the edge), and their difference, tail's minus head's, is the two readings'
difference, ``mu_k``. The report gives both ends' estimates (``mu_hat_tail_m``,
``mu_hat_head_m``) and, as ``mu_hat_m``, what is to be compared with ``mu_true_m``: the
estimator's estimate, or for a both-ends edge the difference of the two.

Centroid drift: the motion of the centroid that nobody commanded. The operator's command at
each time (the centroid velocity its sigmas produce at the desired shape, in the shape's frame;
rotation and scaling about the centroid do not move it) is carried into the world by the shape
frame fitted to the truth at that time and integrated along the truth samples
(:func:`commanded_centroid_motion`); the drift is the true displacement minus that.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from phalanx.analysis import health
from phalanx.core.motion import motion_basis, motion_from_sigmas
from phalanx.errors import InputError
from phalanx.recording.model import Recording
from phalanx.scenario.schema import Scenario
from phalanx.wire import keys
from phalanx.wire.messages import unpack_f32

TOLERANCE_M = health.SHAPE_BAND_M
"""The settling band [m] of a fleet of up to four robots (larger ones: :func:`phalanx.analysis.health.shape_band_m`)."""
WINDOW_S = 5.0
ESTIMATE_WINDOW_S = 30.0
WANDER_FROM_S = 30.0
TRANSIENT_S = 2.0


class EdgeReport(msgspec.Struct, kw_only=True):
    """One edge at the end of the run; see the module docstring for the sign conventions.

    Distances [m] at the last truth sample; errors are means [m] over the window, estimates means
    over the (longer) estimate window (None where no sample): an estimator passes sensor noise
    and the friction compensator's pulses through, so a robot's estimate jitters about its mean
    by ``mu_hat_std_m`` (the standard deviation over the estimate window; for a both-ends edge,
    of the two ends together). ``mu_hat_m`` estimates ``mu_true_m`` (for an edge estimated at both ends: tail's estimate
    minus head's), ``mu_error_m = mu_hat_m - mu_true_m``; ``mu_hat_tail_m`` / ``mu_hat_head_m``
    each end's own estimate where that end estimates the edge (None elsewhere).
    ``mu_hat_final_m`` is the estimate's last value (for a both-ends edge, tail's last minus
    head's), ``mu_error_final_m = mu_hat_final_m - mu_true_m``.
    """

    edge: tuple[int, int]
    estimator: int | None
    estimated_by: list[int]
    desired_distance_m: float
    true_distance_m: float
    shape_error_m: float
    mu_true_m: float
    mu_hat_m: float | None
    mu_error_m: float | None
    mu_hat_tail_m: float | None
    mu_hat_head_m: float | None
    mu_hat_std_m: float | None
    mu_hat_final_m: float | None = None
    mu_error_final_m: float | None = None
    error_tail_m: float | None
    error_head_m: float | None


class RobotReport(msgspec.Struct, kw_only=True):
    """One robot's run, from its telemetry and commands.

    ``tick_rate_hz`` ticks per second of world time; ``tick_period_mean_s`` on its own clock;
    ``compute_time_*_s`` [s]; ``dropped`` the last reported count of malformed messages dropped;
    ``lost_fraction`` the share of (tick, neighbour) pairs with the neighbour not tracked, over
    the whole run, and per neighbour (keys are robot ids as strings); ``telemetry_gaps`` the
    share of its ticks whose telemetry is not in the recording; ``on_time_fraction`` the share of
    ticks on time (:mod:`phalanx.analysis.health` defines all three); ``final_speed_m_s`` true
    speed averaged over the window.
    """

    robot: int
    ticks: int
    commands: int
    tick_rate_hz: float | None
    tick_period_mean_s: float | None
    compute_time_mean_s: float | None
    compute_time_max_s: float | None
    dropped: int
    lost_fraction: float | None
    lost_fraction_by_neighbor: dict[str, float]
    final_speed_m_s: float | None
    telemetry_gaps: float | None = None
    on_time_fraction: float | None = None


class OperatorSegment(msgspec.Struct, kw_only=True):
    """How the shape followed one operator command (one ``seq``), from ``start_s`` to ``end_s`` [s].

    ``commanded_velocity_m_s`` the centroid velocity (vx, vy) [m/s; shape frame] and
    ``commanded_omega_rad_s`` [rad/s] that the robots' sigmas produce at the desired shape;
    measured after ``transient_s`` into the segment: ``centroid_speed_m_s`` mean true centroid
    speed, ``velocity_error_m_s`` mean |true centroid velocity - commanded velocity rotated into
    the world by the shape's fitted frame|, ``omega_rad_s`` rotation rate of the fitted frame
    (in the shape frame's sense). None where the segment is too short to measure.
    ``settling_time_s`` [s from the segment's start]: first time after which every true distance
    stays within the tolerance of the commanded shape at the commanded scale to the segment's
    end (None if it never does).
    """

    seq: int
    label: str
    start_s: float
    end_s: float
    scale: float
    settling_time_s: float | None
    commanded_velocity_m_s: tuple[float, float] | None
    commanded_speed_m_s: float | None
    commanded_omega_rad_s: float | None
    centroid_speed_m_s: float | None
    velocity_error_m_s: float | None
    omega_rad_s: float | None


class Report(msgspec.Struct, kw_only=True):
    """Metrics of one run. Times [s] are from the first truth sample; lengths [m]; speeds [m/s].

    ``settling_time_s``: first time after which every true inter-robot distance stays within
    ``tolerance_m`` of the commanded shape at the commanded scale (desired distance times the
    scale the operator commanded at that time) to the end (None if never). From settling to the
    end (None if never settled): ``centroid_displacement_m`` the centroid's true displacement,
    ``commanded_displacement_m`` what the operator's commands moved it by (module docstring), and
    ``centroid_drift_m`` the length of their difference, the motion nobody commanded (for a run
    without operator motion, the displacement). ``centroid_wander_m``: after the estimators have
    converged, the largest distance of the centroid, net of the commanded motion, from where it
    was at ``wander_from_s`` (30 s, or half the run if that is shorter), over the rest of the
    run; the drift since settling also holds the estimators' start-up transient, this does
    not. ``driven``: some operator command asked for motion. ``final_shape_error_m``: max over edges of the shape error at the end;
    ``rms_shape_error_m``: RMS over edges and samples in the window. ``final_speed_max_m_s``:
    max over robots of the speed averaged over the window.
    """

    fleet: str
    shape: str
    sensor: str
    robots: int
    duration_s: float
    complete: bool
    truncated: bool
    recovered: dict[str, str] | None = None
    tolerance_m: float
    window_s: float
    estimate_window_s: float
    settling_time_s: float | None
    centroid_drift_m: float | None
    wander_from_s: float
    centroid_wander_m: float
    centroid_displacement_m: float | None
    commanded_displacement_m: float | None
    driven: bool
    final_shape_error_m: float
    rms_shape_error_m: float
    final_speed_max_m_s: float
    final_scale: float
    truth_samples: int
    truth_dropped: int
    edges: list[EdgeReport]
    per_robot: list[RobotReport]
    operator_following: list[OperatorSegment]


# ---------------------------------------------------------------------- helpers (data)


def _num(x: float | np.floating[Any] | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _mean(values: ArrayLike) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else None


def _require(recording: Recording) -> Scenario:
    if recording.scenario is None:
        raise InputError(
            f"{recording.path}: the recording has no world/meta message, so its scenario is unknown; "
            "record the world's world/meta key"
        )
    if len(recording.truth) == 0:
        raise InputError(f"{recording.path}: the recording has no truth samples; record the world's truth key")
    n = recording.truth.positions.shape[1]
    if n != recording.scenario.n:
        raise InputError(f"{recording.path}: truth has {n} robots but the scenario {recording.scenario.n}")
    return recording.scenario


def scale_events(recording: Recording) -> list[tuple[float, int, float, float, float, str]]:
    """Distinct operator commands in time order: ``(t [s], seq, scale, scale_target, scale_rate [1/s], label)``.

    A command counts from the first time any robot's copy of that ``seq`` was recorded.
    """
    first: dict[int, tuple[float, int, float, float, float, str]] = {}
    for series in recording.operator.values():
        for k in range(len(series)):
            seq = int(series.seq[k])
            t = float(series.t[k])
            if seq not in first or t < first[seq][0]:
                first[seq] = (
                    t,
                    seq,
                    float(series.scale[k]),
                    float(series.scale_target[k]),
                    float(series.scale_rate[k]),
                    series.labels[k],
                )
    return sorted(first.values())


def _scale_and_rate(
    events: list[tuple[float, int, float, float, float, str]], t: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Commanded scale and scale rate [1/s] at times ``t`` [s] (:func:`health.commanded_scale`)."""
    return health.commanded_scale([(t0, s0, target, r) for t0, _seq, s0, target, r, _label in events], t)


def commanded_scale(recording: Recording, t: ArrayLike) -> np.ndarray:
    """The scale the operator commanded at times ``t`` [s] (1 before any command), ramps included."""
    return _scale_and_rate(scale_events(recording), t)[0]


def edge_distances(recording: Recording) -> np.ndarray:
    """True distances (T, m) [m] of the scenario's edges at the truth samples."""
    scenario = _require(recording)
    e = scenario.edge_index()
    p = recording.truth.positions
    return np.asarray(np.linalg.norm(p[:, e[:, 0]] - p[:, e[:, 1]], axis=2), dtype=float)


def desired_distances(recording: Recording) -> np.ndarray:
    """Desired distances (T, m) [m] at the truth samples: ``d_k`` times the commanded scale."""
    scenario = _require(recording)
    s = commanded_scale(recording, recording.truth.t)
    return np.asarray(s[:, None] * np.asarray(scenario.distances_m)[None, :], dtype=float)


def shape_errors(recording: Recording) -> np.ndarray:
    """Signed shape errors (T, m) [m] at the truth samples (:func:`health.shape_errors`)."""
    scenario = _require(recording)
    s = commanded_scale(recording, recording.truth.t)
    return health.shape_errors(recording.truth.positions, scenario.edges, scenario.distances_m, s)


def edge_roles(scenario: Scenario) -> list[tuple[int | None, list[int], int, int]]:
    """Per edge: ``(estimator, estimated_by, first, second)`` with ``mu_k = reading(first) - reading(second)``."""
    roles: list[tuple[int | None, list[int], int, int]] = []
    for (i, j), (a, b) in zip(scenario.edges, scenario.estimates):
        by = ([i] if a else []) + ([j] if b else [])
        if a:
            roles.append((i, by, i, j))
        elif b:
            roles.append((j, by, j, i))
        else:
            roles.append((None, by, i, j))
    return roles


def true_discrepancy(recording: Recording) -> np.ndarray:
    """True range discrepancy ``mu_k`` (T, m) [m] at the truth samples (module docstring convention)."""
    scenario = _require(recording)
    D = edge_distances(recording)
    bias = np.array([r.range_bias_m for r in scenario.robots])
    gain = np.array([1.0 + r.range_scale_error for r in scenario.robots])
    roles = edge_roles(scenario)
    first = np.array([r[2] for r in roles]) - 1
    second = np.array([r[3] for r in roles]) - 1
    return np.asarray(D * (gain[first] - gain[second])[None, :] + (bias[first] - bias[second])[None, :], dtype=float)


def telemetry_column(recording: Recording, robot: int, neighbor: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t [s], values)`` of robot ``robot``'s per-neighbour telemetry field ``name`` for ``neighbor``.

    ``name`` is ``errors``, ``muhat``, ``ranges`` or ``bearings``; values are NaN where the tick
    did not report the neighbour, and for ``errors`` where it was not tracked. Empty arrays if
    the robot sent no telemetry.
    """
    if name not in ("errors", "muhat", "ranges", "bearings"):
        raise InputError(f"telemetry field {name!r} is not per-neighbour; use errors, muhat, ranges or bearings")
    series = recording.telemetry.get(robot)
    if series is None or neighbor not in series.neighbors:
        return np.zeros(0), np.zeros(0)
    col = series.column(neighbor)
    values = getattr(series, name)[:, col].copy()
    if name == "errors":
        values[~series.tracked[:, col]] = np.nan
    elif name == "muhat":
        values[~series.estimates[:, col]] = np.nan
    return series.t, values


def fitted_frames(recording: Recording) -> tuple[np.ndarray, np.ndarray]:
    """The shape frame fitted to the truth (orthogonal Procrustes, reflection allowed).

    Returns ``Q`` (T, 2, 2) mapping shape-frame vectors to world-frame vectors, and ``angle``
    (T,) [rad; unwrapped] of its rotation part, in the shape frame's sense of rotation (a
    reflected formation turns the other way in the world).
    """
    scenario = _require(recording)
    shape = scenario.shape_positions()
    shape = shape - shape.mean(axis=0)
    X = recording.truth.positions - recording.truth.centroids[:, None, :]
    H = np.einsum("ni,tnj->tij", shape, X)  # (T, 2, 2)
    U, _, Vt = np.linalg.svd(H)
    Q = np.einsum("tji,tkj->tik", Vt, U)  # Vt^T U^T
    det = np.sign(np.linalg.det(Q))
    det[det == 0] = 1.0
    # Q = R(angle) or R(angle) diag(1, -1): either way its first column is (cos, sin) of the angle.
    angle = np.unwrap(np.arctan2(Q[:, 1, 0], Q[:, 0, 0]))
    return Q, angle * det


def _commanded_motion(recording: Recording, scenario: Scenario, seq: int) -> tuple[np.ndarray, float] | None:
    """Centroid velocity (2,) [m/s; shape frame] and omega [rad/s] the sigmas of ``seq`` command."""
    heard = {}
    for r in range(1, scenario.n + 1):
        series = recording.operator.get(r)
        if series is None:
            return None
        msg = None
        for k in range(len(series)):
            if series.seq[k] <= seq:
                msg = series.messages[k]
        if msg is None:
            return None
        heard[r - 1] = (unpack_f32(msg.sigma_translation), unpack_f32(msg.sigma_rotation))
    found = motion_from_sigmas(motion_basis(scenario.edge_index(), scenario.shape_positions()), heard)
    if found is None or len(heard) != scenario.n:
        return None
    vx, vy, omega = found
    return np.array([vx, vy]), omega


def commanded_centroid_motion(recording: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the operator commanded, at the truth samples: ``(velocity, omega, displacement)``.

    ``velocity`` (T, 2) [m/s; world frame] the commanded centroid velocity (shape frame, see
    :func:`_commanded_motion`) carried into the world by the fitted shape frame at each sample;
    ``omega`` (T,) [rad/s] the commanded rotation rate; ``displacement`` (T, 2) [m; world frame]
    that motion integrated from the first sample: each command from the time it was first
    recorded to the next one's, through the mean fitted frame of each sample interval. Zero
    before the first command and during a command whose sigmas could not be read back.
    """
    scenario = _require(recording)
    t = recording.truth.t
    velocity = np.zeros((len(t), 2))
    omega = np.zeros(len(t))
    steps = np.zeros((max(len(t) - 1, 0), 2))
    events = scale_events(recording)
    if events:
        Q, _ = fitted_frames(recording)
        Q_mid = 0.5 * (Q[1:] + Q[:-1])
        for idx, (t0, seq, *_rest) in enumerate(events):
            t1 = events[idx + 1][0] if idx + 1 < len(events) else np.inf
            motion = _commanded_motion(recording, scenario, seq)
            if motion is None:
                continue
            sel = (t >= t0) & (t < t1)
            velocity[sel] = np.einsum("tij,j->ti", Q[sel], motion[0])
            omega[sel] = motion[1]
            overlap = np.clip(np.minimum(t[1:], t1) - np.maximum(t[:-1], t0), 0.0, None)
            steps += overlap[:, None] * np.einsum("tij,j->ti", Q_mid, motion[0])
    displacement = np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    return velocity, omega, displacement


def _slope(t: np.ndarray, y: np.ndarray) -> float | None:
    """Least-squares slope of y over t, centred so absolute clock times cost no precision.

    None when the times don't spread (one instant repeated): no rate can be read from them.
    """
    dt = t - t.mean()
    spread = float(dt @ dt)
    if spread <= 0.0:
        return None
    return float(dt @ (y - y.mean())) / spread


def _operator_following(
    recording: Recording, scenario: Scenario, transient_s: float, ok: np.ndarray
) -> list[OperatorSegment]:
    events = scale_events(recording)
    if not events:
        return []
    truth = recording.truth
    Q, angle = fitted_frames(recording)
    vc = truth.velocities.mean(axis=1)
    t_end = float(truth.t[-1])
    out = []
    for idx, (t0, seq, _s0, _target, _r, label) in enumerate(events):
        t1 = events[idx + 1][0] if idx + 1 < len(events) else t_end
        s_at, _ = _scale_and_rate(events, np.array([t0]))
        motion = _commanded_motion(recording, scenario, seq)
        sel = (truth.t >= t0 + transient_s) & (truth.t <= t1)
        span = np.flatnonzero((truth.t >= t0) & (truth.t <= t1))
        i_seg = settling_index(ok[span]) if len(span) else None
        settle = None if i_seg is None else float(truth.t[span[i_seg]] - t0)
        v_cmd = omega_cmd = speed = err = omega = None
        if motion is not None:
            v_cmd, omega_cmd = motion
            if sel.sum() >= 2:
                world_cmd = np.einsum("tij,j->ti", Q[sel], v_cmd)
                speed = float(np.linalg.norm(vc[sel], axis=1).mean())
                err = float(np.linalg.norm(vc[sel] - world_cmd, axis=1).mean())
                omega = _slope(truth.t[sel], angle[sel])
        out.append(
            OperatorSegment(
                seq=int(seq),
                label=label,
                start_s=float(t0 - truth.t[0]),
                end_s=float(t1 - truth.t[0]),
                scale=float(s_at[0]),
                settling_time_s=settle,
                commanded_velocity_m_s=None if v_cmd is None else (float(v_cmd[0]), float(v_cmd[1])),
                commanded_speed_m_s=None if v_cmd is None else float(np.linalg.norm(v_cmd)),
                commanded_omega_rad_s=_num(omega_cmd),
                centroid_speed_m_s=_num(speed),
                velocity_error_m_s=_num(err),
                omega_rad_s=_num(omega),
            )
        )
    return out


def settling_index(ok: np.ndarray) -> int | None:
    """First index after which ``ok`` (T,) stays True to the end, or None if its last entry is False."""
    ok = np.asarray(ok, dtype=bool)
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if len(bad) else 0


# ---------------------------------------------------------------------- the report


def _check_options(tolerance_m: float | None, window_s: float, transient_s: float, estimate_window_s: float) -> None:
    """:func:`compute_report`'s options, each with the error that names it and its default."""
    if tolerance_m is not None and not tolerance_m > 0:
        raise InputError(
            f"tolerance_m={tolerance_m!r} must be > 0 m; the default is the fleet's shape band (20 mm for 4 robots)"
        )
    if not window_s > 0:
        raise InputError(f"window_s={window_s!r} must be > 0 s; the default is {WINDOW_S}")
    if not estimate_window_s > 0:
        raise InputError(f"estimate_window_s={estimate_window_s!r} must be > 0 s; the default is {ESTIMATE_WINDOW_S}")
    if transient_s < 0:
        raise InputError(f"transient_s={transient_s!r} must be >= 0 s; the default is {TRANSIENT_S}")


def compute_report(
    recording: Recording,
    *,
    tolerance_m: float | None = None,
    window_s: float = WINDOW_S,
    transient_s: float = TRANSIENT_S,
    estimate_window_s: float = ESTIMATE_WINDOW_S,
) -> Report:
    """Metrics of a recorded run (see :class:`Report`).

    ``tolerance_m`` [m] the settling band on every true distance (default: the fleet's
    :func:`phalanx.analysis.health.shape_band_m`, 20 mm up to four robots), ``window_s`` [s] the final
    averaging window, ``estimate_window_s`` [s] the final averaging window of the bias
    estimates (at most the second half of the run, at least ``window_s``; the report gives the
    one used), ``transient_s`` [s] what is skipped at the start of each operator command
    before measuring how the shape follows it. Raises :class:`phalanx.errors.InputError` if the
    recording has no scenario (world/meta) or no truth.
    """
    _check_options(tolerance_m, window_s, transient_s, estimate_window_s)
    scenario = _require(recording)
    if tolerance_m is None:
        tolerance_m = health.shape_band_m(scenario.n)
    truth = recording.truth
    t = truth.t
    t0, t_end = float(t[0]), float(t[-1])
    window = t >= t_end - window_s
    estimate_window_s = min(estimate_window_s, max(window_s, 0.5 * (t_end - t0)))

    D = edge_distances(recording)
    desired = desired_distances(recording)
    err = shape_errors(recording)
    ok = np.all(np.abs(err) <= tolerance_m, axis=1)
    i_settle = settling_index(ok)
    centroids = truth.centroids
    settling_time = None if i_settle is None else float(t[i_settle] - t0)
    _v, omega_cmd, commanded = commanded_centroid_motion(recording)
    driven = bool(np.any(np.linalg.norm(_v, axis=1) > 0) or np.any(omega_cmd != 0))
    drift = displacement = moved_by_command = None
    if i_settle is not None:
        raw = centroids[-1] - centroids[i_settle]
        cmd = commanded[-1] - commanded[i_settle]
        displacement = float(np.linalg.norm(raw))
        moved_by_command = float(np.linalg.norm(cmd))
        drift = float(np.linalg.norm(raw - cmd))
    wander_from = min(WANDER_FROM_S, 0.5 * (t_end - t0))
    i_wander = int(np.searchsorted(t, t0 + wander_from))
    uncommanded = centroids[i_wander:] - commanded[i_wander:]
    wander = float(np.linalg.norm(uncommanded - uncommanded[0], axis=1).max())

    mean_speed = truth.speeds[window].mean(axis=0)  # (n,)
    mu_true = true_discrepancy(recording)[-1]

    edges = []
    for k, ((i, j), (estimator, by, _first, _second)) in enumerate(zip(scenario.edges, edge_roles(scenario))):
        ends, last, spread = {}, {}, []
        for me, other in ((i, j), (j, i)):
            if me in by:
                tt, mh = telemetry_column(recording, me, other, "muhat")
                late = mh[tt >= t_end - estimate_window_s]
                ends[me] = _mean(late)
                reported = mh[np.isfinite(mh)]
                last[me] = float(reported[-1]) if len(reported) else None
                late = late[np.isfinite(late)]
                spread.append(float(np.var(late)) if len(late) else math.nan)
        mu_std = _num(math.sqrt(sum(spread))) if spread else None
        end_i, end_j = ends.get(i), ends.get(j)
        if len(by) == 2:
            mu_hat = None if end_i is None or end_j is None else end_i - end_j
            last_i, last_j = last.get(i), last.get(j)
            mu_final = None if last_i is None or last_j is None else last_i - last_j
        else:
            mu_hat = None if estimator is None else ends.get(estimator)
            mu_final = None if estimator is None else last.get(estimator)
        tt, e_tail = telemetry_column(recording, i, j, "errors")
        th, e_head = telemetry_column(recording, j, i, "errors")
        edges.append(
            EdgeReport(
                edge=(i, j),
                estimator=estimator,
                estimated_by=by,
                desired_distance_m=float(desired[-1, k]),
                true_distance_m=float(D[-1, k]),
                shape_error_m=float(err[-1, k]),
                mu_true_m=float(mu_true[k]),
                mu_hat_m=mu_hat,
                mu_error_m=None if mu_hat is None else float(mu_hat - mu_true[k]),
                mu_hat_tail_m=ends.get(i),
                mu_hat_head_m=ends.get(j),
                mu_hat_std_m=mu_std,
                mu_hat_final_m=mu_final,
                mu_error_final_m=None if mu_final is None else float(mu_final - mu_true[k]),
                error_tail_m=_mean(e_tail[tt >= t_end - window_s]),
                error_head_m=_mean(e_head[th >= t_end - window_s]),
            )
        )

    per_robot = [_robot_report(recording, scenario, r, _num(mean_speed[idx])) for idx, r in enumerate(recording.robots)]

    return Report(
        fleet=scenario.fleet,
        shape=scenario.shape_name,
        sensor=scenario.sensor,
        robots=scenario.n,
        duration_s=recording.duration_s,
        complete=recording.complete,
        truncated=recording.truncated,
        recovered=recording.recovered,
        tolerance_m=tolerance_m,
        window_s=window_s,
        estimate_window_s=estimate_window_s,
        settling_time_s=settling_time,
        centroid_drift_m=drift,
        wander_from_s=wander_from,
        centroid_wander_m=wander,
        centroid_displacement_m=displacement,
        commanded_displacement_m=moved_by_command,
        driven=driven,
        final_shape_error_m=float(np.max(np.abs(err[-1]))),
        rms_shape_error_m=float(np.sqrt(np.mean(err[window] ** 2))),
        final_speed_max_m_s=float(np.max(mean_speed)),
        final_scale=float(commanded_scale(recording, [t_end])[0]),
        truth_samples=len(truth),
        truth_dropped=int(truth.dropped[-1]),
        edges=edges,
        per_robot=per_robot,
        operator_following=_operator_following(recording, scenario, transient_s, ok),
    )


def _robot_report(recording: Recording, scenario: Scenario, r: int, final_speed: float | None) -> RobotReport:
    """Robot ``r``'s :class:`RobotReport` from its telemetry and commands (``final_speed`` [m/s] from the truth)."""
    tel = recording.telemetry.get(r)
    cmds = recording.commands.get(r)
    commands = len(cmds) if cmds is not None else 0
    if tel is None or not len(tel):
        return RobotReport(
            robot=r,
            ticks=0,
            commands=commands,
            tick_rate_hz=None,
            tick_period_mean_s=None,
            compute_time_mean_s=None,
            compute_time_max_s=None,
            dropped=0,
            lost_fraction=None,
            lost_fraction_by_neighbor={},
            final_speed_m_s=final_speed,
        )
    span = float(tel.t[-1] - tel.t[0])
    rate = (len(tel) - 1) / span if span > 0 else None
    by_nbr = dict(zip(map(str, tel.neighbors), map(float, health.lost_neighbours_each(tel.tracked))))
    whole = keys.telemetry(scenario.fleet, r) not in recording.decimated and bool(np.all(tel.tick >= 0))
    return RobotReport(
        robot=r,
        ticks=len(tel),
        commands=commands,
        tick_rate_hz=_num(rate),
        tick_period_mean_s=_mean(tel.tick_period),
        compute_time_mean_s=_mean(tel.compute_time),
        compute_time_max_s=_num(np.max(tel.compute_time)),
        dropped=int(tel.dropped[-1]),
        lost_fraction=_num(health.lost_neighbours(tel.tracked)),
        lost_fraction_by_neighbor=by_nbr,
        final_speed_m_s=final_speed,
        telemetry_gaps=health.telemetry_gaps(tel.tick) if whole else None,
        on_time_fraction=_mean(health.ticks_on_time(tel.tick_period, scenario.robots[r - 1].rate_hz)),
    )


def recording_state(report: Report) -> str:
    """How the recording was left, in words: complete, recovered (from which file, and what was
    lost), or a crashed writer's file read up to its last complete record."""
    r = report.recovered
    if r is not None:
        if r.get("writer_finished") == "true":
            return f"recovered from {r.get('from', '?')}, whose writer had finished: nothing lost"
        lost = int(r.get("torn_tail_bytes", "0") or 0)
        tail = f"a torn tail of {lost} bytes lost" if lost else "no torn tail"
        return (
            f"recovered from {r.get('from', '?')} after its writer crashed: {r.get('messages', '?')} messages kept, "
            f"{tail}, and what the writer had not yet flushed (about its last second) was never in the file"
        )
    if report.complete:
        return "complete"
    return "crashed writer, truncated tail skipped" if report.truncated else "crashed writer (no summary)"


def report_to_json(report: Report) -> str:
    """The report as one JSON object."""
    return msgspec.json.encode(report).decode()


def report_from_json(text: str) -> Report:
    """A report back from :func:`report_to_json`."""
    return msgspec.json.decode(text, type=Report)


def _mm(x: float | None) -> str:
    return "   n/a" if x is None else f"{x * 1000:+6.1f}"


def _pct(fraction: float | None) -> str:
    return "  n/a" if fraction is None else f"{fraction * 100:5.1f}"


def format_report(report: Report) -> str:
    """A short human summary of a report (lengths in mm where they are small)."""
    settle = "never" if report.settling_time_s is None else f"{report.settling_time_s:.2f} s"
    if report.centroid_drift_m is None:
        drift = "n/a (never settled)"
    elif report.driven:
        drift = (
            f"{report.centroid_drift_m:.3f} m net of the commanded motion (moved {report.centroid_displacement_m:.3f} m, "
            f"commanded {report.commanded_displacement_m:.3f} m)"
        )
    else:
        drift = f"{report.centroid_drift_m:.3f} m"
    status = recording_state(report)
    lines = [
        f"fleet {report.fleet}: {report.robots} robots, shape {report.shape}, sensor {report.sensor}, "
        f"{report.duration_s:.1f} s recorded ({status})",
        f"settling (all distances within {report.tolerance_m * 1000:.0f} mm): {settle}",
        f"centroid drift since settling: {drift}",
        f"centroid wander after t = {report.wander_from_s:g} s: {report.centroid_wander_m:.3f} m "
        f"({'net of the commanded motion, ' if report.driven else ''}largest distance from where it was then)",
        f"final shape error: max {report.final_shape_error_m * 1000:.1f} mm, "
        f"RMS over the last {report.window_s:.0f} s {report.rms_shape_error_m * 1000:.1f} mm (scale {report.final_scale:g})",
        f"final speed (max over robots, mean over the last {report.window_s:.0f} s): {report.final_speed_max_m_s * 100:.2f} cm/s",
        "",
        "edge     estimator  mu_true  mu_hat  mu_err  mu_end  hat_tail hat_head  err_tail err_head  [mm]",
    ]
    for e in report.edges:
        who = "-" if e.estimator is None else ("both" if len(e.estimated_by) == 2 else str(e.estimator))
        lines.append(
            f"{e.edge[0]}-{e.edge[1]:<6} {who:>9}  {_mm(e.mu_true_m)}  {_mm(e.mu_hat_m)}  {_mm(e.mu_error_m)}  "
            f"{_mm(e.mu_hat_final_m)}  {_mm(e.mu_hat_tail_m)}   {_mm(e.mu_hat_head_m)}  {_mm(e.error_tail_m)}   {_mm(e.error_head_m)}"
        )
    lines.append(f"(mu_hat, mu_err: mean over the last {report.estimate_window_s:g} s; mu_end: the final value)")
    lines += ["", "robot  ticks  rate[Hz]  nbrs lost[%]  gaps[%]  on time[%]  dropped  compute[ms]"]
    for r in report.per_robot:
        rate = "  n/a" if r.tick_rate_hz is None else f"{r.tick_rate_hz:5.2f}"
        comp = "  n/a" if r.compute_time_mean_s is None else f"{r.compute_time_mean_s * 1000:5.2f}"
        lost, gaps, on_time = (_pct(x) for x in (r.lost_fraction, r.telemetry_gaps, r.on_time_fraction))
        lines.append(
            f"{r.robot:>5}  {r.ticks:>5}  {rate:>8}  {lost:>12}  {gaps:>7}  {on_time:>10}  {r.dropped:>7}  {comp:>11}"
        )
    if report.operator_following:
        width = max(11, *(len(s.label) for s in report.operator_following))
        lines += [
            "",
            f"{'operator command':<{width + 5}}  from[s]  cmd speed[m/s]  centroid[m/s]  vel error[m/s]  "
            "omega cmd/meas[rad/s]  settled[s]",
        ]
        for s in report.operator_following:

            def f(x: float | None, w: int = 6, p: int = 3) -> str:
                return f"{'n/a':>{w}}" if x is None else f"{x:{w}.{p}f}"

            lines.append(
                f"{s.seq:>4} {s.label:<{width}} {s.start_s:7.1f}  {f(s.commanded_speed_m_s, 14)}  "
                f"{f(s.centroid_speed_m_s, 13)}  {f(s.velocity_error_m_s, 14)}  "
                f"{f(s.commanded_omega_rad_s)}/{f(s.omega_rad_s)}  {f(s.settling_time_s, 10, 1)}"
            )
    return "\n".join(lines)
