"""The live status of a run, and its health verdict: numbers that cannot say "fine" when it is not.

:class:`FleetStatus` is fed the decoded samples the launcher's monitor hears (as the
``recorder`` user it may subscribe everything of the fleet): ``telemetry/K``, ``truth`` and
``op/K``. It keeps, per robot (:class:`RobotStatus`):

- tracked / expected neighbours, neighbours lost [%] and telemetry gaps [%] over its last
  :data:`~phalanx.analysis.health.WINDOW_TICKS` ticks;
- the worst edge error [mm] over the *tracked* neighbours only (an untracked neighbour's
  error is reported as 0 on the wire: it is not an error of 0, it is no measurement) and the
  mu-hats [mm]; a non-finite value (the codec drops such a sample) is shown and counted as
  such, never skipped (a skipped sample froze the old table at its last finite value);
- the operator command in force (seq and label as heard on ``op/K``), ticks on time [%] over
  the same window, and when the robot was last heard: a row not heard for :data:`STALE_S` is
  shown stale.

And for the fleet: the *true* shape error (from ``truth``, against the scale the operator
commanded, from the ``op/K`` commands heard), world lag (the largest excess of wall
time over world time between two truth samples [ms]) and late truth samples (gaps of more
than two truth periods), the recorder's bytes written, restarts.

:func:`verdict` turns the final status into a :class:`Verdict`: healthy, or unhealthy with
reasons (tracks lost, shape beyond its band, a process dead, the report failed, non-finite
telemetry). ``phalanx up`` prints it last and exits 1 when it is unhealthy.

Shape error, commanded scale, neighbours lost, telemetry gaps and ticks on time are the
functions of :mod:`phalanx.analysis.health`, which the cockpit and the report call too.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.markup import escape
from rich.table import Table

from phalanx.analysis import health
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.keys import UNIDENTIFIED as UNIDENTIFIED_SESSIONS
from phalanx.wire.messages import OperatorCommand, Telemetry, Truth, seq_newer, unpack_f32

STALE_S = 1.5
"""A robot not heard for this long [s] is stale (about 7 ticks at 5 Hz)."""


@dataclass
class RobotStatus:
    robot: int
    expected: int
    ticks: int = 0
    tracked: int = 0
    worst_error_m: float = math.nan  # over tracked neighbours; nan: none tracked or never heard
    nonfinite: int = 0  # ticks with a non-finite error or mu-hat
    muhat_m: dict[int, float] = field(default_factory=dict)
    operator_seq: int = -1
    scale: float = 1.0
    last_heard: float | None = None  # [s; monotonic]
    links_lost: list[str] = field(default_factory=list)  # the port's device links lost at the last tick
    # the last health.WINDOW_TICKS ticks: tracked flags, tick counts, tick periods [s; own clock]
    window_tracked: deque[list[bool]] = field(default_factory=lambda: deque(maxlen=health.WINDOW_TICKS))
    window_ticks: deque[int] = field(default_factory=lambda: deque(maxlen=health.WINDOW_TICKS))
    window_periods: deque[float] = field(default_factory=lambda: deque(maxlen=health.WINDOW_TICKS))

    def lost_pct(self) -> float:
        """Neighbours lost [%] over the window (:func:`health.lost_neighbours`); 0 before any tick."""
        if not self.window_tracked or not self.expected:
            return 0.0
        return 100.0 * float(health.lost_neighbours([row[: self.expected] for row in self.window_tracked]))

    def gaps_pct(self) -> float:
        """Telemetry gaps [%] over the window (:func:`health.telemetry_gaps`)."""
        return 100.0 * health.telemetry_gaps(list(self.window_ticks))

    def on_time_pct(self, rate_hz: float) -> float | None:
        """Ticks on time [%] over the window (:func:`health.ticks_on_time`); None before any tick."""
        if not self.window_periods:
            return None
        return 100.0 * float(np.mean(health.ticks_on_time(list(self.window_periods), rate_hz)))

    def stale(self, now: float) -> bool:
        return self.last_heard is None or now - self.last_heard > STALE_S


class FleetStatus:
    """The run's status from decoded samples (thread-safe: fed from a subscriber thread)."""

    def __init__(self, scenario, *, clock=time.monotonic):
        self.scenario = scenario
        self.fleet = scenario.fleet
        self.clock = clock
        self.rates_hz = {r.id: float(r.rate_hz) for r in scenario.robots}  # each robot's own control rate
        self.truth_period = 1.0 / float(scenario.world.truth_rate_hz)
        self.edges = np.asarray(scenario.edges, dtype=np.int64).reshape(-1, 2)
        self.distances = np.asarray(scenario.distances_m, dtype=float)
        self.scale_commands: list[health.ScaleCommand] = []  # (heard [s; monotonic], scale, target, rate)
        self._newest_seq = -1
        self.robots = {r.id: RobotStatus(r.id, len(r.neighbors)) for r in scenario.robots}
        self.labels: dict[tuple[int, int], str] = {}  # (robot, seq) -> label, from op/K
        self.true_error_m = math.nan
        self.truth_stamp = math.nan
        self.truth_heard: float | None = None
        self.truths = 0
        self.world_lag_s = 0.0
        self.late_truths = 0
        self._lock = threading.Lock()
        self._decoders: dict = {}

    # ------------------------------------------------------------ input

    def receive(self, key: str, payload: bytes) -> None:
        """A raw sample on the fleet's key space: decode and take it (unknown kinds are ignored)."""
        kind = key.split("/")[2] if key.count("/") >= 2 else ""
        if kind not in ("telemetry", "truth", "op"):
            return
        dec = self._decoders.get(kind)
        if dec is None:
            dec = self._decoders[kind] = decoder_for_kind(kind, self.fleet)
        msg = dec.decode(key, payload)
        if msg is None and kind == "telemetry":
            self.invalid_telemetry(key)
        elif isinstance(msg, Telemetry):
            self.telemetry(msg)
        elif isinstance(msg, Truth):
            self.truth(msg)
        elif isinstance(msg, OperatorCommand):
            self.operator(msg)

    def operator(self, msg: OperatorCommand, now: float | None = None) -> None:
        """An ``op/K`` sample: its label, and a new command's scale ramp from when it was first heard."""
        now = self.clock() if now is None else now
        with self._lock:
            self.labels[(msg.robot, msg.seq)] = msg.label
            if seq_newer(msg.seq, self._newest_seq):
                self._newest_seq = msg.seq
                self.scale_commands.append((now, msg.scale, msg.scale_target, msg.scale_rate))
                del self.scale_commands[:-1]  # only the newest ramp decides the scale from now on

    def invalid_telemetry(self, key: str, now: float | None = None) -> None:
        """A telemetry sample the codec dropped (non-finite or malformed): the robot was heard,
        and what it sent is not a number to show (the old table kept its last finite value)."""
        try:
            row = self.robots.get(int(key.rsplit("/", 1)[1]))
        except ValueError:
            return
        if row is None:
            return
        with self._lock:
            row.last_heard = self.clock() if now is None else now
            row.nonfinite += 1
            row.worst_error_m = math.inf

    def telemetry(self, msg, now: float | None = None) -> None:
        row = self.robots.get(msg.robot)
        if row is None:
            return
        now = self.clock() if now is None else now
        errors = np.asarray(unpack_f32(msg.errors), dtype=float)
        mu = np.asarray(unpack_f32(msg.muhat), dtype=float)
        tracked = np.asarray(msg.tracked, dtype=bool)[: len(errors)]
        est = np.asarray(msg.estimates, dtype=bool)[: len(mu)]
        finite = bool(np.all(np.isfinite(errors)) and np.all(np.isfinite(mu)))
        with self._lock:
            row.ticks += 1
            row.last_heard = now
            row.tracked = int(np.count_nonzero(tracked))
            flags = [bool(x) for x in msg.tracked] + [False] * max(row.expected - len(msg.tracked), 0)
            if row.window_ticks and msg.tick < row.window_ticks[-1]:  # the agent restarted: a new window
                row.window_tracked.clear()
                row.window_ticks.clear()
                row.window_periods.clear()
            row.window_tracked.append(flags)
            row.window_ticks.append(msg.tick if msg.tick >= 0 else msg.seq)
            row.window_periods.append(float(msg.tick_period))
            if not finite:
                row.nonfinite += 1
            e = errors[tracked] if len(tracked) == len(errors) else errors[:0]
            if not finite:
                row.worst_error_m = math.inf
            else:
                row.worst_error_m = float(np.max(np.abs(e))) if len(e) else math.nan
            row.muhat_m = {int(j): float(m) for j, m, k in zip(msg.neighbors, mu, est) if k}
            row.operator_seq = int(getattr(msg, "operator_seq", -1))
            row.scale = float(msg.scale)
            row.links_lost = sorted(name for name, state in getattr(msg, "links", {}).items() if state == "lost")

    def truth(self, msg, now: float | None = None) -> None:
        now = self.clock() if now is None else now
        p = np.asarray(unpack_f32(msg.positions), dtype=float).reshape(-1, 2)
        with self._lock:
            if self.truth_heard is not None and math.isfinite(self.truth_stamp):
                wall = now - self.truth_heard
                world = float(msg.stamp) - self.truth_stamp
                if wall > 2.0 * self.truth_period:
                    self.late_truths += 1
                self.world_lag_s = max(self.world_lag_s, wall - world)
            self.truth_heard = now
            self.truth_stamp = float(msg.stamp)
            self.truths += 1
            if len(self.edges) and len(p) >= int(self.edges.max()):
                scale = float(health.commanded_scale(self.scale_commands, now)[0])
                self.true_error_m = health.shape_error(p, self.edges, self.distances, scale)

    # ------------------------------------------------------------ output

    def snapshot(self) -> dict:
        """Everything as plain data (for the verdict, tests and ``--json``)."""
        now = self.clock()
        with self._lock:
            robots = {}
            for r, s in self.robots.items():
                robots[r] = {
                    "tracked": s.tracked,
                    "expected": s.expected,
                    "lost_pct": s.lost_pct(),
                    "gaps_pct": s.gaps_pct(),
                    "ticks": s.ticks,
                    "on_time_pct": s.on_time_pct(self.rates_hz[r]),
                    "worst_error_mm": s.worst_error_m * 1e3,
                    "nonfinite": s.nonfinite,
                    "muhat_mm": {j: m * 1e3 for j, m in s.muhat_m.items()},
                    "operator_seq": s.operator_seq,
                    "label": self.labels.get((r, s.operator_seq), ""),
                    "stale": s.stale(now),
                    "last_heard_s": None if s.last_heard is None else now - s.last_heard,
                    "links_lost": list(s.links_lost),
                }
            return {
                "robots": robots,
                "true_error_mm": self.true_error_m * 1e3,
                "band_mm": health.shape_band_m(len(self.robots)) * 1e3,
                "truths": self.truths,
                "world_lag_ms": self.world_lag_s * 1e3,
                "late_truths": self.late_truths,
                "truth_age_s": None if self.truth_heard is None else now - self.truth_heard,
            }

    def table(self, title: str, processes: dict[str, tuple[int | None, bool, str]], fleet_line: str = ""):
        """A rich table: one row per robot, then the other processes; ``processes``: name -> (pid, alive, note)."""
        snap = self.snapshot()
        t = Table(title=title, caption=fleet_line or None)
        for col in (
            "process",
            "pid",
            "alive",
            "tracked",
            "nbrs lost [%]",
            "gaps [%]",
            "max |e| [mm]",
            "mu-hat [mm]",
            "command",
            "on time",
            "last heard [s]",
        ):
            t.add_column(escape(col))  # "[mm]" is rich markup otherwise, and the units vanish
        for name, (pid, alive, note) in processes.items():
            alive_txt = "yes" if alive else f"[red]no[/red] {note}".strip()
            if not name.startswith("agent-"):
                t.add_row(name, str(pid), alive_txt, "", "", "", "", "", "", "", "")
                continue
            r = snap["robots"].get(int(name.split("-")[1]))
            if r is None:
                continue
            stale = r["stale"]
            err = r["worst_error_mm"]
            err_txt = (
                ("[red]lost[/red]" if r["tracked"] == 0 and r["ticks"] else "-")
                if math.isnan(err)
                else ("[red]non-finite[/red]" if math.isinf(err) else f"{err:.1f}")
            )
            tracked = f"{r['tracked']}/{r['expected']}"
            if r["tracked"] < r["expected"] and r["ticks"]:
                tracked = f"[red]{tracked}[/red]"
            mu = " ".join(
                f"{j}:{m:+.1f}" if math.isfinite(m) else f"{j}:[red]{m}[/red]" for j, m in sorted(r["muhat_mm"].items())
            )
            cmd = "-" if r["operator_seq"] < 0 else f"{r['operator_seq'] % 100000} {r['label']}".strip()
            heard = "never" if r["last_heard_s"] is None else f"{r['last_heard_s']:.1f}"
            if stale:
                heard = f"[red]{heard} STALE[/red]"
            on_time = "-" if r["on_time_pct"] is None else f"{r['on_time_pct']:.0f} %"
            lost, gaps = f"{r['lost_pct']:.0f}", f"{r['gaps_pct']:.0f}"
            if r["links_lost"]:
                heard = f"{heard} [red]{','.join(r['links_lost'])} LOST[/red]"
            t.add_row(name, str(pid), alive_txt, tracked, lost, gaps, err_txt, mu, cmd, on_time, heard)
        return t

    def fleet_line(
        self, recorder_bytes: int | None = None, restarts: str = "", duplicate_logins: dict[str, int] | None = None
    ) -> str:
        s = self.snapshot()
        err = s["true_error_mm"]
        err_txt = "n/a" if math.isnan(err) else f"{err:.1f} mm"
        age = s["truth_age_s"]
        parts = [
            f"true shape error {err_txt}",
            f"world lag {s['world_lag_ms']:.0f} ms",
            f"late truth {s['late_truths']}",
            "truth " + ("never" if age is None else f"{age:.1f} s ago"),
        ]
        if recorder_bytes is not None:
            parts.append(f"recorded {recorder_bytes / 1e6:.1f} MB")
        if restarts:
            parts.append(restarts)
        strangers = (duplicate_logins or {}).get(UNIDENTIFIED_SESSIONS, 0)
        doubles = {u: n for u, n in (duplicate_logins or {}).items() if u != UNIDENTIFIED_SESSIONS}
        if doubles:
            parts.append("DUPLICATE LOGIN " + ", ".join(f"{u} ({n} sessions)" for u, n in sorted(doubles.items())))
        if strangers:
            parts.append(f"UNIDENTIFIED SESSION ({strangers}: a password used without its session id, or a raw client)")
        return "  ".join(parts)


@dataclass
class Verdict:
    healthy: bool
    reasons: list[str]

    def line(self) -> str:
        return "up verdict healthy" if self.healthy else "up verdict UNHEALTHY: " + "; ".join(self.reasons)


def _robot_reasons(robots: dict) -> list[str]:
    """The verdict's reasons that are about robots: lost tracks, silence, a lost device link of
    the agent's port, non-finite numbers."""
    reasons = []
    lost = [r for r, s in robots.items() if s["tracked"] < s["expected"]]
    if lost:
        reasons.append("tracks lost by robot " + ",".join(map(str, sorted(lost))))
    stale = [r for r, s in robots.items() if s["stale"]]
    if stale:
        reasons.append("no telemetry lately from robot " + ",".join(map(str, sorted(stale))))
    links = [f"{r} ({','.join(s['links_lost'])})" for r, s in sorted(robots.items()) if s.get("links_lost")]
    if links:
        reasons.append("device link lost on robot " + ", ".join(links))
    bad = [r for r, s in robots.items() if s["nonfinite"]]
    if bad:
        reasons.append("non-finite telemetry from robot " + ",".join(map(str, sorted(bad))))
    return reasons


def verdict(
    snap: dict,
    *,
    dead: list[str] | tuple[str, ...] = (),
    report_error: str | None = None,
    band_m: float | None = None,
    duplicate_logins: list[str] | tuple[str, ...] = (),
) -> Verdict:
    """Healthy only if every robot tracks all its neighbours, was heard lately with none of its
    port's device links lost and sent finite numbers, the true shape error is within ``band_m``
    [m] (default: the fleet's, :func:`phalanx.analysis.health.shape_band_m`, in the snapshot), no process is dead, no user's credentials were held by two sessions at once
    (``duplicate_logins``; the name :data:`UNIDENTIFIED_SESSIONS` there: a session the router
    could not name) and the report was written."""
    reasons = _robot_reasons(snap["robots"])
    err = snap["true_error_mm"]
    band_mm = band_m * 1e3 if band_m is not None else snap.get("band_mm", health.SHAPE_BAND_M * 1e3)
    if math.isnan(err):
        reasons.append("no ground truth heard")
    elif not err <= band_mm:
        reasons.append(
            f"true shape error {err:.1f} mm beyond the {band_mm:.0f} mm band of {len(snap['robots'])} robots"
        )
    if dead:
        reasons.append("process dead: " + ",".join(dead))
    doubles = sorted(u for u in duplicate_logins if u != UNIDENTIFIED_SESSIONS)
    if doubles:
        reasons.append("two sessions logged in as " + ",".join(doubles))
    if UNIDENTIFIED_SESSIONS in duplicate_logins:
        reasons.append("a session that no identity names logged in (the router's log has its address)")
    if report_error:
        reasons.append(f"report failed: {report_error}")
    return Verdict(not reasons, reasons)


def write_summary(
    path,
    *,
    exit_code: int,
    verdict: Verdict,
    status: dict | None,
    died: int,
    unclean: list[str],
    restarts: dict[str, int],
    reconnect_s: list[float],
) -> None:
    """``<run dir>/up.json``: how the run ended (exit status, verdict and reasons, restarts per
    child, router reconnection times [s], the final status). Non-finite numbers become null."""

    def clean(x):
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    data = {
        "exit": exit_code,
        "healthy": verdict.healthy,
        "reasons": verdict.reasons,
        "died": died,
        "unclean": unclean,
        "restarts": restarts,
        "restarts_total": sum(restarts.values()),
        "router_reconnect_s": reconnect_s,
        "status": status,
    }
    try:
        Path(path).write_text(json.dumps(clean(data), indent=2) + "\n")
    except OSError as exc:
        logging.getLogger("phalanx.up").warning("up summary not written path=%s error=%s", path, exc)
