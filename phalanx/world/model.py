"""The world model: ground truth, physics and sensors of a fleet, stateful and free of I/O.

:class:`World` owns the robots' poses, their sensor errors and the obstacles. It advances a
fixed-rate physics grid (:mod:`phalanx.world.kinematics`) and sweeps every robot's LIDAR beam by
beam in time (:mod:`phalanx.world.lidar`). The world server and the lock-step simulator drive
it with the same calls::

    world = World(scenario, rng)
    world.apply_command(cmd)                 # VelocityCommand, body frame
    scans = world.advance(world.next_scan_time())

Timing rules (all on the world clock [s]):

- Physics ticks are at ``k / physics_rate_hz``; ``advance(until)`` runs every tick ``<= until``.
- A command applied at world time ``t`` is latched at the first tick strictly after ``t`` and
  held from there (zero-order hold). Robots start stopped. A robot whose last command was
  applied more than ``command_timeout_s`` before a tick stops at that tick (motor watchdog).
- Between ticks a robot moves in a straight line at its latched velocity, so its position is
  defined at any time; ``positions`` and ``truth()`` give it at ``world.time``.
- Robot ``i``'s sweep ``s`` starts at ``phase_i + s * sweep_period_s`` (``phase_i`` is
  ``sweep_phase_s`` modulo the sweep period); beam ``b`` is taken at
  ``start + b * sweep_period_s / beams`` against the bodies where they were then, and the
  scan is stamped with the time of its last beam. The pose history that makes this possible
  is the motion in force since each of the latest latches (a small ring covering more than a
  sweep): it gives every robot's exact position at any tick or time in it, in closed form.

Randomness comes only from the injected generator, drawn scan by scan in time order, so the
output depends on the seed and the command times, not on how ``advance`` calls split time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from phalanx.scenario.schema import Scenario, scenario_to_json
from phalanx.wire.messages import (
    FleetShape,
    RangeBearing,
    Scan,
    ScanMessage,
    Truth,
    VelocityCommand,
    WorldMeta,
    pack_f32,
)
from phalanx.world import kinematics as kin
from phalanx.world import lidar as lid

BEARING_NOISE_RAD = math.radians(0.2)
"""Standard deviation of the ideal sensor's bearing noise [rad]."""

_NO_WATCHDOG = 2**62
"""The watchdog tick of a PI base that has had no command (never)."""


class World:
    """Ground truth and sensors of the fleet in ``scenario``; randomness from ``rng`` only.

    Arrays follow the robots' order ``scenario.robots`` (index ``i`` is robot id ``i + 1``).
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator):
        if not isinstance(scenario, Scenario):
            raise TypeError(
                f"scenario is a {type(scenario).__name__}; pass a resolved phalanx.scenario.schema.Scenario"
            )
        if not isinstance(rng, np.random.Generator):
            raise TypeError(
                f"rng is a {type(rng).__name__}; pass a numpy.random.Generator, "
                "e.g. numpy.random.default_rng(scenario.seed)"
            )
        ids = [r.id for r in scenario.robots]
        if ids != list(range(1, len(ids) + 1)):
            raise ValueError(
                f"robot ids {ids} are not 1..n in order; resolve the scenario with phalanx.scenario.resolve.resolve"
            )
        self._scenario = scenario
        self._rng = rng
        w = scenario.world
        self._lidar = w.lidar
        self._body = w.body
        self._rate = float(w.physics_rate_hz)
        self._timeout = float(w.command_timeout_s)
        self._max_speed = float(w.max_speed_m_s)
        self._deadzone = float(w.friction_deadzone_m_s)
        # stiction: the threshold for a robot already moving (the hard dead-zone when not given)
        kinetic = w.friction_kinetic_m_s
        self._kinetic = self._deadzone if kinetic is None else min(float(kinetic), self._deadzone)
        self._ideal = scenario.sensor == "ideal"
        self._spikes = w.lidar.outlier_probability > 0.0
        n = len(ids)
        self._n = n
        self._ids = ids
        robots = scenario.robots
        self._headings = np.array([r.heading_rad for r in robots], dtype=float)
        self._headings_list = [float(h) for h in self._headings]
        self._scale = np.array([r.range_scale_error for r in robots], dtype=float)
        self._bias = np.array([r.range_bias_m for r in robots], dtype=float)
        self._neighbors = [list(r.neighbors) for r in robots]
        self._neighbor_index = [np.asarray(r.neighbors, dtype=np.int64) - 1 for r in robots]
        self._sensed = [np.concatenate([[k], nb]) for k, nb in enumerate(self._neighbor_index)]
        self._obstacles = lid.obstacles_from_spec(scenario.obstacles)

        self._motion = kin.Motion.at_rest([r.position_m for r in robots])
        # The PI base (world.base = "pi"): its wheel-speed loops, stepped on every physics tick.
        self._wheels: kin.WheelLoop | None = None
        if w.base == "pi":
            self._wheels = kin.WheelLoop(
                kp=float(w.pi.kp),
                ki=float(w.pi.ki_per_s),
                tau=float(w.pi.motor_time_constant_s),
                static=self._deadzone,
                kinetic=self._kinetic,
                stribeck=float(w.pi.stribeck_speed_m_s),
                max_speed=self._max_speed,
                dt=1.0 / self._rate,
            )
        self._reset_wheels()
        self._cos, self._sin = np.cos(self._headings), np.sin(self._headings)
        self._tick = 0
        self._time = 0.0
        self._pending: dict[int, tuple[float, float, float]] = {}

        # Sweep schedule.
        beams = int(self._lidar.beams)
        period = float(self._lidar.sweep_period_s)
        self._beams = beams
        self._period = period
        self._beam_dt = period / beams
        self._increment = 2.0 * math.pi / beams
        self._phase = [float(r.sweep_phase_s % period) for r in robots]
        self._sweep = [0] * n
        self._seq = [0] * n
        self._beam_index = np.arange(beams, dtype=float)
        self._stamps = [self._sweep_stamp(i) for i in range(n)]
        self._next_stamp = min(self._stamps)
        self._others = [np.array([j for j in range(n) if j != i], dtype=np.int64) for i in range(n)]
        angles = [lid.beam_angles(h, beams) for h in self._headings]
        self._beam_dx = [np.cos(a) for a in angles]
        self._beam_dy = [np.sin(a) for a in angles]
        # how far from a robot's sensor a beam can still hit that robot [m]: its housing, and its
        # chassis when beams can return from one
        self._reach = max(self._body.sensor_radius_m, lid.chassis_reach(self._body) if self._spikes else 0.0)

        # Pose history: the motion in force from each of the latest latches on. Latches fall on
        # distinct ticks, so ``keep`` of them cover more than a sweep; the buffer holds twice that
        # and drops the older half when full. Rows of ``_hist``: anchor x, y [m; world],
        # velocity x, y [m/s; world], start, stop [s]; columns: robots; last axis: latches.
        self._keep = math.ceil(period * self._rate) + 4
        self._hist = np.zeros((6, n, 2 * self._keep))
        self._hist_start = np.full(2 * self._keep, np.inf)
        # an upper bound of every robot's speed over each entry [m/s] (|vx| + |vy|; inf across a
        # teleport): how far robots can move during a sweep, for the ray casting's culling
        self._hist_speed = np.zeros(2 * self._keep)
        self._nhist = 0
        self._record(0.0)
        self._scenario_json: str | None = None

    # ---------------------------------------------------------------- state

    @property
    def time(self) -> float:
        """World clock [s]; 0 at construction."""
        return self._time

    @property
    def fleet(self) -> str:
        """The fleet's name (the key space ``phalanx/<fleet>/...``)."""
        return self._scenario.fleet

    @property
    def robot_ids(self) -> list[int]:
        """Robot ids ``1..n``, in array order."""
        return list(self._ids)

    @property
    def command_timeout_s(self) -> float:
        """Watchdog timeout [s]: a robot whose last command is older than this stops."""
        return self._timeout

    @property
    def physics_rate_hz(self) -> float:
        return self._rate

    @property
    def positions(self) -> np.ndarray:
        """Robot positions (n, 2) [m; world frame] at ``time`` (= their LIDAR positions)."""
        return kin.positions_at(self._motion, self._time)

    @property
    def headings(self) -> np.ndarray:
        """Robot headings (n,) [rad; world frame]: the body x axis; fixed."""
        return self._headings.copy()

    @property
    def velocities(self) -> np.ndarray:
        """Robot velocities (n, 2) [m/s; world frame] in force at ``time``."""
        return kin.velocities_at(self._motion, self._tick / self._rate)

    def truth(self) -> Truth:
        """Ground truth at ``time``, for recording."""
        return Truth(
            stamp=self._time,
            positions=pack_f32(self.positions),
            headings=pack_f32(self._headings),
            velocities=pack_f32(self.velocities),
        )

    def meta(self) -> WorldMeta:
        """The resolved scenario (biases included), for recording."""
        if self._scenario_json is None:
            self._scenario_json = scenario_to_json(self._scenario)
        return WorldMeta(
            fleet=self._scenario.fleet,
            stamp=self._time,
            sensor=self._scenario.sensor,
            scenario_json=self._scenario_json,
        )

    def fleet_shape(self) -> FleetShape:
        """The desired shape, graph and limits, for the operator (:func:`fleet_shape`)."""
        return fleet_shape(self._scenario, self._time)

    def snapshot(self) -> dict[str, Any]:
        """The state a restarted world resumes from: world time [s], positions (n, 2) [m; world],
        scan sequence numbers. JSON-ready; see :meth:`restore`."""
        return {
            "fleet": self._scenario.fleet,
            "time": self._time,
            "positions": [[float(x), float(y)] for x, y in self.positions],
            "seq": list(self._seq),
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Resume from :meth:`snapshot`: robots at rest at its positions at its world time.

        Commands in flight are not restored (the motor watchdog would have stopped them);
        sweeps continue on their own schedule from the first one that starts at or after the
        restored time, scan sequence numbers from where they were.
        """
        if snap.get("fleet") != self._scenario.fleet:
            raise ValueError(f"snapshot of fleet {snap.get('fleet')!r}, not {self._scenario.fleet!r}")
        pos = np.asarray(snap["positions"], dtype=float).reshape(-1, 2)
        t = float(snap["time"])
        if pos.shape != (self._n, 2) or not np.all(np.isfinite(pos)) or not (math.isfinite(t) and t >= 0):
            raise ValueError(
                f"snapshot with {len(pos)} positions at time {t!r}: needs {self._n} finite "
                "positions and a finite time >= 0"
            )
        self._time = t
        self._tick = kin.tick_at_or_before(t, self._rate)
        self._pending.clear()
        self._reset_wheels()
        m = kin.Motion.at_rest(pos)
        self._motion = kin.Motion(np.full(self._n, t), m.anchor, m.velocity, m.stop)
        self._hist[:] = 0.0
        self._hist_start[:] = np.inf
        self._hist_speed[:] = 0.0
        self._nhist = 0
        self._record(t)
        self._sweep = [max(0, math.ceil((t - self._phase[i]) / self._period - 1e-9)) for i in range(self._n)]
        self._seq = [int(q) for q in snap.get("seq", self._seq)][: self._n]
        self._stamps = [self._sweep_stamp(i) for i in range(self._n)]
        self._next_stamp = min(self._stamps)

    # ---------------------------------------------------------------- inputs and time

    def apply_command(self, cmd: VelocityCommand) -> None:
        """Hold ``cmd`` (vx, vy) [m/s; body frame of robot ``cmd.robot``] from the next physics tick on.

        ``cmd.stamp`` is the robot's own clock and is not used; the watchdog counts from the
        world time at which the command is applied. A later command before that tick replaces it.
        """
        if not isinstance(cmd, VelocityCommand):
            raise TypeError(f"cmd is a {type(cmd).__name__}; pass a phalanx.wire.messages.VelocityCommand")
        if not 1 <= cmd.robot <= self._n:
            raise ValueError(f"command for robot {cmd.robot}: not in the fleet (robots 1-{self._n})")
        if not (math.isfinite(cmd.vx) and math.isfinite(cmd.vy)):
            raise ValueError(
                f"command for robot {cmd.robot}: velocity ({cmd.vx}, {cmd.vy}) is not finite; "
                "drop the message at decoding"
            )
        self._pending[cmd.robot - 1] = (float(cmd.vx), float(cmd.vy), self._time)

    def teleport(self, robot: int, position: ArrayLike) -> None:
        """Put robot ``robot`` (id) at ``position`` (2,) [m; world frame], at rest, from the last
        physics tick on (a fault for tests: a robot kicked away from its neighbours)."""
        if not 1 <= robot <= self._n:
            raise ValueError(f"robot {robot} is not in the fleet (robots 1-{self._n})")
        p = np.asarray(position, dtype=float).reshape(2)
        if not np.isfinite(p).all():
            raise ValueError(f"position {position!r} is not finite")
        t = self._tick / self._rate
        i = robot - 1
        m = kin.relatch(self._motion, [i], t, [(0.0, 0.0)], [math.inf])
        m.anchor[i] = p
        self._motion = m
        self._pending.pop(i, None)
        self._wheel_state.velocity[i] = 0.0
        self._wheel_state.integral[i] = 0.0
        self._record(t)
        self._hist_speed[self._nhist - 1] = np.inf  # a jump: no sweep across it is culled

    def next_scan_time(self) -> float:
        """World time [s] at which the next scan (of any robot) completes, after ``time``."""
        return self._next_stamp

    def advance(self, until: float) -> list[ScanMessage]:
        """Run the physics ticks in ``(time, until]`` and return the scans finished in that interval.

        Scans come in time order (ties by robot id): :class:`Scan` for the LIDAR, or
        :class:`RangeBearing` for the ideal sensor. Afterwards ``time == until``.
        """
        until = float(until)
        if not math.isfinite(until):
            raise ValueError(f"until={until!r} is not a finite time [s]")
        if until < self._time:
            raise ValueError(f"until={until!r} is before the world time {self._time!r}; time only moves forward")
        target = kin.tick_at_or_before(until, self._rate)
        if self._wheels is not None:
            return self._advance_wheels(self._wheels, until, target)
        if target > self._tick:
            if self._pending:
                self._latch(self._tick + 1)
            self._tick = target
        out = self._finish_scans(until) if self._next_stamp <= until else []
        self._time = until
        return out

    # ---------------------------------------------------------------- physics

    def _latch(self, tick: int) -> None:
        """Latch the pending commands at ``tick`` and record the new motion in the pose history."""
        t_latch = tick / self._rate
        idx, vel, stop = [], [], []
        m = self._motion
        for i, (vx, vy, t_applied) in self._pending.items():
            idx.append(i)
            moving = t_latch < m.stop[i] and (m.velocity[i, 0] != 0.0 or m.velocity[i, 1] != 0.0)
            threshold = self._kinetic if moving else self._deadzone
            vel.append(kin.command_velocity(vx, vy, self._headings_list[i], self._max_speed, threshold))
            stop.append(max(kin.watchdog_tick(t_applied, self._timeout, self._rate), tick) / self._rate)
        self._pending.clear()
        self._motion = kin.relatch(self._motion, idx, t_latch, vel, stop)
        self._record(t_latch)

    def _reset_wheels(self) -> None:
        """PI bases at rest: no velocity, integrators at zero, no command, no watchdog pending."""
        self._wheel_state = kin.WheelLoopState.at_rest(self._n)
        self._wheel_command = np.zeros((self._n, 2))
        self._wheel_watchdog = np.full(self._n, _NO_WATCHDOG, dtype=np.int64)

    def _advance_wheels(self, wheels: kin.WheelLoop, until: float, target: int) -> list[ScanMessage]:
        """:meth:`advance` on the PI base: every physics tick up to ``target`` stepped, in chunks
        that the pose history holds, each chunk's finished scans cast before the next."""
        out: list[ScanMessage] = []
        while True:
            if self._tick < target:
                if self._pending:
                    self._latch_wheels(self._tick + 1)
                self._run_wheels(wheels, min(target, self._tick + self._keep))
            done = self._tick >= target
            horizon = until if done else min(until, (self._tick + 1) / self._rate)
            if self._next_stamp <= horizon:
                out.extend(self._finish_scans(horizon))
            if done:
                break
        self._time = until
        return out

    def _latch_wheels(self, tick: int) -> None:
        """The pending commands become the PI loops' commands at ``tick`` (saturated, body frame);
        each re-arms its robot's watchdog and re-enables its motor."""
        for i, (vx, vy, t_applied) in self._pending.items():
            self._wheel_command[i] = (vx, vy)
            self._wheel_watchdog[i] = max(kin.watchdog_tick(t_applied, self._timeout, self._rate), tick)
            self._wheel_state.enabled[i] = 1.0
        self._pending.clear()
        self._wheel_command = kin.saturate(self._wheel_command, self._max_speed)

    def _run_wheels(self, wheels: kin.WheelLoop, end: int) -> None:
        """Step the PI bases through ticks ``tick + 1 .. end`` and record each tick's motion."""
        first = self._tick + 1
        ticks = end - self._tick
        self._wheel_state, body = kin.wheel_loop_run(
            self._wheel_state, self._wheel_command, wheels, first, ticks, self._wheel_watchdog
        )
        vx = self._cos * body[:, :, 0] - self._sin * body[:, :, 1]  # (ticks, n) [m/s; world frame]
        vy = self._sin * body[:, :, 0] + self._cos * body[:, :, 1]
        dt = 1.0 / self._rate
        # anchors tick by tick, p[k + 1] = p[k] + dt v[k], summed in order from the last tick's
        # motion: the same additions however advance() calls split time, so the same bits
        m = self._motion
        ax = np.add.accumulate(np.vstack([m.anchor[:, 0] + dt * m.velocity[:, 0], dt * vx[:-1]]), axis=0)
        ay = np.add.accumulate(np.vstack([m.anchor[:, 1] + dt * m.velocity[:, 1], dt * vy[:-1]]), axis=0)
        starts = np.arange(first, end + 1) / self._rate
        self._make_room(ticks)
        j = self._nhist
        h = self._hist
        h[0, :, j : j + ticks] = ax.T
        h[1, :, j : j + ticks] = ay.T
        h[2, :, j : j + ticks] = vx.T
        h[3, :, j : j + ticks] = vy.T
        h[4, :, j : j + ticks] = starts
        h[5, :, j : j + ticks] = np.inf
        self._hist_start[j : j + ticks] = starts
        self._hist_speed[j : j + ticks] = np.max(np.abs(vx) + np.abs(vy), axis=1)
        self._nhist = j + ticks
        self._motion = kin.Motion(
            np.full(self._n, starts[-1]),
            np.stack([ax[-1], ay[-1]], axis=1),
            np.stack([vx[-1], vy[-1]], axis=1),
            np.full(self._n, np.inf),
        )
        self._tick = end

    def _make_room(self, entries: int) -> None:
        """Drop the older half of the pose history if ``entries`` more would not fit."""
        if self._nhist + entries > self._hist.shape[2]:
            keep = self._keep
            self._hist[:, :, :keep] = self._hist[:, :, self._nhist - keep : self._nhist]
            self._hist_start[:keep] = self._hist_start[self._nhist - keep : self._nhist]
            self._hist_start[keep:] = np.inf
            self._hist_speed[:keep] = self._hist_speed[self._nhist - keep : self._nhist]
            self._nhist = keep

    def _record(self, t_latch: float) -> None:
        self._make_room(1)
        j = self._nhist
        m = self._motion
        h = self._hist
        h[0, :, j] = m.anchor[:, 0]
        h[1, :, j] = m.anchor[:, 1]
        h[2, :, j] = m.velocity[:, 0]
        h[3, :, j] = m.velocity[:, 1]
        h[4, :, j] = m.start
        h[5, :, j] = m.stop
        self._hist_start[j] = t_latch
        self._hist_speed[j] = float(np.max(np.abs(m.velocity[:, 0]) + np.abs(m.velocity[:, 1]), initial=0.0))
        self._nhist = j + 1

    def _segments(self, t: np.ndarray) -> np.ndarray:
        """The pose history's entry (r,) in force at each of the sorted times ``t`` (r,) [s]."""
        newest = self._nhist - 1
        if t[0] >= self._hist_start[newest]:  # the whole sweep since the last latch
            return np.full(len(t), newest)
        seg = np.searchsorted(self._hist_start, t, side="right") - 1
        if seg[0] < 0:
            raise RuntimeError(f"pose history starts at {self._hist_start[0]} s; time {t[0]} s is older")
        return seg

    def _track(self, robots: np.ndarray | int, seg: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions x, y [m; world frame] of ``robots`` at times ``t`` in history entries ``seg``
        (all three broadcast together); elementwise, so a robot's position has the same bits
        whichever others are computed beside it."""
        g = self._hist[:, robots, seg]
        return kin.track(g[0], g[1], g[2], g[3], g[4], g[5], t)

    def _pose_at(self, t: float, robots: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Positions x, y (n,) [m; world frame] of every robot (or ``robots``) at one time ``t`` [s]."""
        j = int(np.searchsorted(self._hist_start, t, side="right")) - 1
        if j < 0:
            raise RuntimeError(f"pose history starts at {self._hist_start[0]} s; time {t} s is older")
        g = self._hist[:, robots, j]
        return kin.track(g[0], g[1], g[2], g[3], g[4], g[5], t)

    # ---------------------------------------------------------------- sensors

    def _sweep_stamp(self, i: int) -> float:
        """World time [s] of the last beam of robot ``i``'s next sweep."""
        return self._phase[i] + (self._sweep[i] * self._beams + self._beams - 1) * self._beam_dt

    def _finish_scans(self, horizon: float) -> list[ScanMessage]:
        due: list[tuple[float, int, int]] = []
        stamps = self._stamps
        for i in range(self._n):
            while stamps[i] <= horizon:
                due.append((stamps[i], i, self._sweep[i]))
                self._sweep[i] += 1
                stamps[i] = self._sweep_stamp(i)
        self._next_stamp = min(stamps)
        due.sort()
        make = self._range_bearing if self._ideal else self._scan
        return [make(stamp, i, s) for stamp, i, s in due]

    def _next_seq(self, i: int) -> int:
        self._seq[i] += 1
        return self._seq[i]

    def _scan(self, stamp: float, i: int, sweep: int) -> Scan:
        """Robot ``i``'s sweep ``sweep``: each beam cast at its own time against the robots that
        can change its reading (:meth:`_within_range`), each of them only by the beams that can
        reach it (:func:`lidar.beam_windows`)."""
        beams = self._beams
        t = self._phase[i] + (sweep * beams + self._beam_index) * self._beam_dt
        seg = self._segments(t)
        ox, oy = self._track(i, seg, t)
        normals = self._rng.standard_normal(beams)
        cut = lid.range_cut(normals, self._scale[i], self._bias[i], self._lidar)
        # how far sensor and target can move from where they are at mid-sweep, together [m]
        slack = float(self._hist_speed[seg[0] : seg[-1] + 1].max()) * (t[-1] - t[0])
        rows, mx, my, cx, cy = self._within_range(i, t, cut + self._reach + slack)
        targets = self._others[i][rows]
        heading, body, dx, dy = self._headings_list[i], self._body, self._beam_dx[i], self._beam_dy[i]
        radii = (
            (body.sensor_radius_m + slack, lid.chassis_reach(body) + slack)
            if self._spikes
            else (body.sensor_radius_m + slack,)
        )
        windows = lid.beam_windows(cx, cy, heading, beams, mx, my, radii)
        k, beam = lid.expand_windows(*windows[0], beams)
        px, py = self._track(targets[k], seg[beam], t[beam])
        housing = (beam, px, py)
        chassis = None
        if self._spikes:
            # the spikes are drawn (robot, beam) for every other robot in order, as if each were
            # cast; the rows of robots out of range are skipped, not drawn
            drawn = self._draw_rows(len(self._others[i]), rows)
            k, beam = lid.expand_windows(*windows[1], beams)
            hit = drawn[k, beam] < self._lidar.outlier_probability
            k, beam = k[hit], beam[hit]
            j = targets[k]
            qx, qy = self._track(j, seg[beam], t[beam])
            chassis = (beam, qx, qy, self._cos[j], self._sin[j])
        true = lid.cast_pairs(ox, oy, dx, dy, housing, chassis, body, self._obstacles)
        ranges = lid.measure(true, self._scale[i], self._bias[i], self._lidar, normals)
        return Scan(
            robot=i + 1,
            seq=self._next_seq(i),
            stamp=stamp,
            angle_min=0.0,
            angle_increment=self._increment,
            sweep_period=self._period,
            ranges=pack_f32(ranges),
        )

    def _within_range(
        self, i: int, t: np.ndarray, reach: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        """The other robots within ``reach`` [m] of robot ``i`` at mid-sweep (beam times ``t``).

        Returns their rows in ``_others[i]`` (ascending), their positions x, y at mid-sweep and the
        sensor's there [m; world frame]. The caller's ``reach`` is the sweep's range cut (beyond it
        every reading is no return) plus how far from its sensor a beam can hit a robot
        (:func:`lidar.chassis_reach`) plus how far the two can move apart during the sweep: no
        beam can hit a robot beyond it short of the cut.
        """
        x, y = self._pose_at(0.5 * (t[0] + t[-1]))
        others = self._others[i]
        mx, my = x[others], y[others]
        cx, cy = float(x[i]), float(y[i])
        if not math.isfinite(reach):
            return np.arange(len(others)), mx, my, cx, cy
        rows = np.flatnonzero(np.hypot(mx - cx, my - cy) <= reach)
        return rows, mx[rows], my[rows], cx, cy

    def _draw_rows(self, total: int, rows: np.ndarray) -> np.ndarray:
        """Uniform draws (len(rows), beams) of the given rows of a (total, beams) block, the rest
        of the block skipped: the generator ends where drawing the whole block leaves it."""
        beams = self._beams
        if len(rows) == total:
            return self._rng.random((total, beams))
        out = np.empty((len(rows), beams))
        # runs of consecutive rows: where each starts in ``rows`` and how many rows it holds
        starts = np.flatnonzero(np.diff(rows, prepend=-2) != 1).tolist()
        ends = [*starts[1:], len(rows)]
        at = 0  # the block's row the generator stands at
        for lo, hi in zip(starts, ends):
            first = int(rows[lo])
            self._skip((first - at) * beams)
            out[lo:hi] = self._rng.random((hi - lo, beams))
            at = first + hi - lo
        self._skip((total - at) * beams)
        return out

    def _skip(self, draws: int) -> None:
        """Move the generator on by ``draws`` uniform draws without making them (PCG64 jumps;
        a generator that cannot is drawn and the draws dropped)."""
        if draws <= 0:
            return
        advance = getattr(self._rng.bit_generator, "advance", None)
        if advance is not None:
            advance(draws)
        else:
            self._rng.random(draws)

    def _range_bearing(self, stamp: float, i: int, sweep: int) -> RangeBearing:
        k = len(self._neighbor_index[i])
        # the robot and its neighbours only: row 0 is the robot
        px, py = self._pose_at(stamp, self._sensed[i])
        range_normals = self._rng.standard_normal(k)
        bearing_normals = self._rng.standard_normal(k)
        ranges, bearings = lid.ideal(
            px[0],
            py[0],
            self._headings[i],
            px[1:],
            py[1:],
            self._scale[i],
            self._bias[i],
            self._lidar,
            range_normals,
            bearing_normals,
            BEARING_NOISE_RAD,
        )
        return RangeBearing(
            robot=i + 1,
            seq=self._next_seq(i),
            stamp=stamp,
            neighbors=list(self._neighbors[i]),
            ranges=pack_f32(ranges),
            bearings=pack_f32(bearings),
        )


def fleet_shape(scenario: Scenario, stamp: float = 0.0) -> FleetShape:
    """What the operator may know of ``scenario``: robot ids, edges, the desired shape [m; shape
    frame], distances [m] and the limits; built field by field from those parts only (no pose,
    heading, bias, clock or guess of any robot)."""
    limits = {f: float(getattr(scenario.limits, f)) for f in scenario.limits.__struct_fields__}
    return FleetShape(
        fleet=scenario.fleet,
        stamp=float(stamp),
        sensor=scenario.sensor,
        robots=[r.id for r in scenario.robots],
        edges=[(int(a), int(b)) for a, b in scenario.edges],
        shape=pack_f32(scenario.shape_positions().reshape(-1)),
        distances=pack_f32(scenario.distances_m),
        limits=limits,
        source=scenario.source,
    )
