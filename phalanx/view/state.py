"""What the cockpit page shows, computed from decoded messages (no I/O, no Zenoh).

:class:`ViewState` takes the messages a view receives (``WorldMeta``, ``Truth``, ``Telemetry``,
scans, and the operator's command in force when it has one) and produces two JSON-ready dicts:

- :meth:`ViewState.setup`: what changes only with the scenario (robot ids, edges, desired
  distances, desired shape, obstacles, body sizes, the agents' tick rate);
- :meth:`ViewState.frame`: the fleet now: each robot's pose [m, rad; world frame] and health,
  each edge's true error and mu-hat, the desired shape fitted to the robots (the *ghost*), the
  scans as world points, the command in force and a health verdict.

``now`` arguments are the view's own clock [s]: wall time live, log time in a replay. Nothing
here uses another process's stamp except to label the frame with the world time of its truth.

Shape error (against the scale the operator commanded), neighbours lost, telemetry gaps and
ticks on time are the functions of :mod:`phalanx.analysis.health`, which ``phalanx up``'s status
and the report call too. The commanded scale comes from the ``op/K`` commands the view hears
(:meth:`ViewState.on_operator`: a replay's recording, or a live view that may read them); a view
that hears none takes the scale in the robots' telemetry, the command as they run it.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phalanx.analysis import health
from phalanx.core.shapes import fit_shape
from phalanx.scenario.schema import CircleObstacle, RectangleObstacle, Scenario, WallObstacle, scenario_from_json
from phalanx.wire.messages import (
    OperatorCommand,
    RangeBearing,
    Scan,
    Telemetry,
    Truth,
    WorldMeta,
    seq_newer,
    unpack_f32,
)

SILENT_S = 2.0
"""A robot whose telemetry is older than this [s; view clock] is reported silent."""

ERROR_DEGRADED_M = 0.05
"""An edge whose true error exceeds this [m] makes the verdict ``degraded``."""

WINDOW = health.WINDOW_TICKS
"""Telemetry messages per robot over which gaps %, neighbours lost % and ticks-on-time % are computed."""

SCAN_POINTS = 120
"""At most this many points of each robot's scan are sent to the page."""


@dataclass
class _RobotHealth:
    telemetry: Telemetry | None = None
    received_at: float = -math.inf
    ticks: deque[int] = field(default_factory=lambda: deque(maxlen=WINDOW))
    periods: deque[float] = field(default_factory=lambda: deque(maxlen=WINDOW))
    tracked: deque[list[bool]] = field(default_factory=lambda: deque(maxlen=WINDOW))
    scan: Scan | RangeBearing | None = None


def _r(x: float, digits: int = 5) -> float:
    return round(float(x), digits)


class ViewState:
    """The cockpit's state; every ``on_*`` method may be called from any thread."""

    def __init__(self, scenario: Scenario | None = None):
        self._lock = threading.Lock()
        self.scenario: Scenario | None = None
        self._setup: dict[str, Any] | None = None
        self.setup_version = 0
        self._truth: Truth | None = None
        self._robots: dict[int, _RobotHealth] = {}
        self.command: dict[str, Any] | None = None
        self.replay: dict[str, Any] | None = None
        self.messages = 0
        self._meta_json: str | None = None
        self._scale_commands: list[health.ScaleCommand] = []  # the newest op/K command heard
        self._newest_seq = -1
        if scenario is not None:
            self._set_scenario(scenario)

    # ------------------------------------------------------------------ input

    def on_meta(self, msg: WorldMeta, now: float) -> None:
        """The world's resolved scenario; a changed one replaces the setup."""
        with self._lock:
            self.messages += 1
            if msg.scenario_json == self._meta_json:
                return
        try:
            scenario = scenario_from_json(msg.scenario_json)
        except Exception:  # noqa: BLE001 - a bad meta must not stop the view
            return
        with self._lock:
            self._meta_json = msg.scenario_json
            self._set_scenario(scenario)

    def _set_scenario(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._robots = {r.id: _RobotHealth() for r in scenario.robots}
        self._truth = None
        self._setup = self._make_setup(scenario)
        self.setup_version += 1

    def on_truth(self, msg: Truth, now: float) -> None:
        with self._lock:
            self.messages += 1
            self._truth = msg

    def on_telemetry(self, msg: Telemetry, now: float) -> None:
        with self._lock:
            self.messages += 1
            h = self._robots.get(msg.robot)
            if h is None:
                return
            # count ticks: a tick can send more commands than its own (friction pulses), so
            # gaps in seq are not lost telemetry; seq only from an agent that does not count
            count = msg.tick if msg.tick >= 0 else msg.seq
            if h.ticks and count < h.ticks[-1]:  # the agent restarted: start its window again
                h.ticks.clear()
                h.periods.clear()
                h.tracked.clear()
            h.telemetry = msg
            h.received_at = now
            h.ticks.append(count)
            h.periods.append(msg.tick_period)
            h.tracked.append(list(msg.tracked))

    def on_operator(self, msg: OperatorCommand, now: float) -> None:
        """An ``op/K`` command: a new one's scale ramp counts from ``now`` (the commanded scale)."""
        with self._lock:
            self.messages += 1
            if seq_newer(msg.seq, self._newest_seq):
                self._newest_seq = msg.seq
                self._scale_commands = [(now, msg.scale, msg.scale_target, msg.scale_rate)]

    def on_scan(self, msg: Scan | RangeBearing, now: float) -> None:
        with self._lock:
            self.messages += 1
            h = self._robots.get(msg.robot)
            if h is not None:
                h.scan = msg

    def set_command(self, command: dict[str, Any] | None) -> None:
        """What the operator part knows: ``{"label", "seq", "sent_seq", "sent_label", ...}``."""
        with self._lock:
            self.command = command

    def reset(self) -> None:
        """Forget everything but the scenario (a replay seeks)."""
        with self._lock:
            self._truth = None
            self._scale_commands, self._newest_seq = [], -1
            if self.scenario is not None:
                self._robots = {r.id: _RobotHealth() for r in self.scenario.robots}

    # ------------------------------------------------------------------ output

    def setup(self) -> dict[str, Any] | None:
        with self._lock:
            return None if self._setup is None else dict(self._setup, version=self.setup_version)

    @staticmethod
    def _make_setup(s: Scenario) -> dict[str, Any]:
        obstacles = []
        for o in s.obstacles:
            if isinstance(o, CircleObstacle):
                obstacles.append({"type": "circle", "center": list(o.center_m), "radius": o.radius_m})
            elif isinstance(o, RectangleObstacle):
                obstacles.append(
                    {
                        "type": "rectangle",
                        "center": list(o.center_m),
                        "size": list(o.size_m),
                        "angle": math.radians(o.angle_deg),
                    }
                )
            elif isinstance(o, WallObstacle):
                obstacles.append({"type": "wall", "start": list(o.start_m), "end": list(o.end_m)})
        body = s.world.body
        return {
            "fleet": s.fleet,
            "robots": [r.id for r in s.robots],
            "edges": [list(e) for e in s.edges],
            "distances": list(s.distances_m),
            "estimates": [list(e) for e in s.estimates],
            "shape": [list(p) for p in s.shape_m],
            "shape_name": s.shape_name,
            "obstacles": obstacles,
            "body": {
                "sensor_radius": body.sensor_radius_m,
                "length": body.chassis_length_m,
                "width": body.chassis_width_m,
                "offset": body.chassis_offset_m,
            },
            "rate_hz": s.agent.rate_hz,
            "sensor": s.sensor,
        }

    def frame(self, now: float) -> dict[str, Any]:
        """The fleet now, as the page draws it (see the module docstring)."""
        with self._lock:
            s = self.scenario
            out: dict[str, Any] = {
                "now": _r(now, 3),
                "messages": self.messages,
                "setup_version": self.setup_version,
                "command": self.command,
                "replay": self.replay,
            }
            if s is None:
                out.update(
                    t=None, robots=[], edges=[], health={"verdict": "waiting", "reasons": ["no world/meta heard yet"]}
                )
                return out
            ids = [r.id for r in s.robots]
            n = len(ids)
            pos = heads = None
            if self._truth is not None:
                p = unpack_f32(self._truth.positions)
                h = unpack_f32(self._truth.headings)
                if len(p) == 2 * n and len(h) == n:
                    pos, heads = p.reshape(n, 2), h
            out["t"] = None if self._truth is None else _r(self._truth.stamp, 3)
            reasons: list[str] = []
            out["robots"] = robots = [
                self._robot_row(rid, i, pos, heads, now, s.robots[i].rate_hz, reasons) for i, rid in enumerate(ids)
            ]
            scales = [tm.scale for rid in ids if (tm := self._robots[rid].telemetry) is not None]
            if self._scale_commands:
                scale = float(health.commanded_scale(self._scale_commands, now)[0])
            else:  # no op/K heard: the command as the robots run it
                scale = float(np.median(scales)) if scales else 1.0
            out["scale"] = _r(scale, 4)
            out["edges"] = edges = self._edge_rows(s, pos, scale)
            worst = max(edges, key=lambda e: abs(e.get("err", 0.0)), default=None)
            if pos is not None:
                ghost, theta, c = fit_shape(pos, s.shape_positions() * scale)
                out["ghost"] = [[_r(x), _r(y)] for x, y in ghost]
                out["shape_theta"] = _r(theta, 5)
                out["centroid"] = [_r(c[0]), _r(c[1])]
            else:
                reasons.insert(0, "no truth heard yet")
            if worst is not None and abs(worst.get("err", 0.0)) > ERROR_DEGRADED_M:
                reasons.append(f"edge {worst['a']}-{worst['b']}: off by {100 * worst['err']:+.1f} cm")
            verdict = "ok" if not reasons else ("down" if all(r.get("silent", False) for r in robots) else "degraded")
            out["health"] = {"verdict": verdict, "reasons": reasons[:6]}
            return out

    def _robot_row(
        self,
        rid: int,
        i: int,
        pos: np.ndarray | None,
        heads: np.ndarray | None,
        now: float,
        rate_hz: float,
        reasons: list[str],
    ) -> dict[str, Any]:
        """Robot ``rid``'s row (index ``i`` in the truth); what is wrong with it goes to ``reasons``."""
        hl = self._robots[rid]
        tm = hl.telemetry
        row: dict[str, Any] = {"id": rid}
        if pos is not None and heads is not None:
            row.update(x=_r(pos[i, 0]), y=_r(pos[i, 1]), h=_r(heads[i], 4))
            if hl.scan is not None:
                row["scan"] = self._scan_points(hl.scan, pos[i], heads[i])
        if tm is None:
            row.update(silent=True)
            reasons.append(f"robot {rid}: no telemetry yet")
            return row
        row.update(self._telemetry_row(hl, tm, now, rate_hz))
        if row["silent"]:
            reasons.append(f"robot {rid}: silent for {row['age']:.1f} s")
        elif row["tracked"] < row["neighbors"]:
            reasons.append(f"robot {rid}: tracks {row['tracked']} of {row['neighbors']} neighbours")
        return row

    def _edge_rows(self, s: Scenario, pos: np.ndarray | None, scale: float) -> list[dict[str, Any]]:
        """Each edge's desired length at ``scale``, its true error (the shape error) and both ends' mu-hats."""
        errors = None if pos is None else health.shape_errors(pos, s.edges, s.distances_m, scale)
        edges = []
        for k, ((a, b), d) in enumerate(zip(s.edges, s.distances_m)):
            e: dict[str, Any] = {"a": a, "b": b, "d": _r(d * scale)}
            if errors is not None:
                e["err"] = _r(float(errors[k]))
            e["muhat"] = [self._muhat(a, b), self._muhat(b, a)]
            edges.append(e)
        return edges

    @staticmethod
    def _telemetry_row(hl: _RobotHealth, tm: Telemetry, now: float, rate_hz: float) -> dict[str, Any]:
        """One robot's health from its newest telemetry ``tm`` and its window (:mod:`phalanx.analysis.health`)."""
        age = now - hl.received_at
        m = len(tm.neighbors)
        lost = health.lost_neighbours([(t + [False] * m)[:m] for t in hl.tracked]) if m else 0.0
        return dict(
            age=_r(age, 2),
            silent=age > SILENT_S,
            tracked=sum(1 for t in tm.tracked if t),
            neighbors=m,
            gaps=_r(100 * health.telemetry_gaps(list(hl.ticks)), 1),
            lost=_r(100 * float(lost), 1),
            on_time=_r(100 * float(np.mean(health.ticks_on_time(list(hl.periods), rate_hz))), 1),
            scale=_r(tm.scale, 4),
            operator_seq=tm.operator_seq,
            vx=_r(tm.vx, 4),
            vy=_r(tm.vy, 4),
            dropped=tm.dropped,
        )

    def _muhat(self, robot: int, other: int) -> float | None:
        tm = self._robots[robot].telemetry
        if tm is None or other not in tm.neighbors:
            return None
        j = tm.neighbors.index(other)
        if j >= len(tm.estimates) or not tm.estimates[j]:
            return None
        mu = unpack_f32(tm.muhat)
        return _r(mu[j], 6) if j < len(mu) else None

    @staticmethod
    def _scan_points(scan: Scan | RangeBearing, p: np.ndarray, heading: float) -> list[list[float]]:
        """The scan's returns as world points [m] (drawn from the robot's pose now)."""
        if isinstance(scan, Scan):
            r = unpack_f32(scan.ranges)
            ang = scan.angle_min + scan.angle_increment * np.arange(len(r))
        else:
            r = unpack_f32(scan.ranges)
            ang = unpack_f32(scan.bearings)
        keep = r > 0
        r, ang = r[keep], ang[keep]
        if len(r) > SCAN_POINTS:
            idx = np.linspace(0, len(r) - 1, SCAN_POINTS).astype(int)
            r, ang = r[idx], ang[idx]
        a = ang + heading
        xs, ys = p[0] + r * np.cos(a), p[1] + r * np.sin(a)
        return [[round(float(x), 3), round(float(y), 3)] for x, y in zip(xs, ys)]
