"""The tracker: from the circles of each scan (:mod:`phalanx.agents.circles`) to each neighbour's
relative position, in the robot's own body frame; and the paper's robots' reading of a scan.

Steps 5-6 of the scan pipeline (1-4 are the detector's):

5. **Associate and track.** (:class:`Perception`) each neighbour's track is predicted with the
   robot's own last command (the relative position of ``j`` changes by ``-u_i dt``), circles are
   matched to tracks greedily by distance within ``gate_m``, one circle per neighbour. A match
   that jumps from a recent track's prediction is held back until the next scan confirms it
   (a one-scan glitch is never used). A neighbour not seen coasts on its prediction for up to
   ``lost_timeout_s`` and is then flagged not tracked (it is re-acquired when a circle appears
   inside its gate again).
6. **Re-acquire.** (:meth:`Perception._reacquire`, only while a neighbour is lost) a lost track
   stops coasting on the neighbour's estimated velocity, and is searched for in a gate that grows
   with the time it has been lost (``REACQUIRE_GROWTH_M_S``, up to ``REACQUIRE_GATE_M``) around
   two anchors: its last measured position and the robot's a-priori guess. While another
   neighbour is tracked, the shape says where the lost one is instead (the guess turned and
   scaled by the similarity that maps the tracked neighbours' guesses onto their tracks): a
   track lost to the formation's own motion (it turned, scaled, or was pushed about) is searched
   for where the shape puts it now, not where it was last seen or where it started, which a
   robot that is not this one's neighbour may have taken. A neighbour never
   seen (its guess farther than ``gate_m`` from where it stands) is lost from the first scan on,
   and searched for around its guess alone. The nearest circle not
   already taken by a tracked neighbour becomes its predicted position, and the next scan confirms
   it through the ordinary association (so one stray return is never used for control).

The range reported for a matched neighbour is the fitted centre distance, unfiltered: the
controller and the bias estimator must see what the sensor says.

**Paper mode** (``config.perception == "paper"``, the paper's robots as built): none of the
above. Each neighbour is read off the beams aimed at its housing (within the housing's angular
half-width of its predicted bearing) whose returns lie on the housing or in front of it (within
a housing's diameter plus ``validate_m`` of the predicted centre); the nearest of those returns,
plus the housing radius, along its beam, is the neighbour's centre, used as it is. A beam that
hit the neighbour's chassis in front of the housing reads short (the paper's spikes); the
nearest of a few noisy returns reads a little short too, and the bearing is a beam's (1 degree
steps on the paper's scanner). If no aimed beam returns there, the nearest return within
``gate_m`` of the prediction is taken (re-acquisition). No despiking, no circle fit, no glitch
check.

Frames: every position is [m; the robot's body frame = sensor frame], bearings [rad; body frame],
counter-clockwise from the body x axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phalanx.agents.circles import NO_CIRCLES, Circles, PerceptionParams, ScanGeometry, detect_circles
from phalanx.agents.inputs import LidarSweep, RangeBearingReading, ScanInput
from phalanx.scenario.agent_config import AgentConfig

REACQUIRE_GATE_M = 1.0
"""Largest search radius around a lost neighbour's last position or a-priori guess [m]."""
REACQUIRE_GROWTH_M_S = 0.1
"""How fast that search radius grows, from ``gate_m``, while the neighbour stays lost [m/s]."""


def associate(predicted: np.ndarray, detected: np.ndarray, gate_m: float) -> np.ndarray:
    """Match detections to tracks: for each of the k ``predicted`` (k, 2) [m] the index of its
    detection in ``detected`` (m, 2) [m], or -1. Greedy by distance, one detection per track and
    one track per detection, only pairs closer than ``gate_m`` [m]."""
    k = len(predicted)
    match = np.full(k, -1, dtype=np.int64)
    m = len(detected)
    if k == 0 or m == 0:
        return match
    dist = np.hypot(predicted[:, None, 0] - detected[None, :, 0], predicted[:, None, 1] - detected[None, :, 1])
    # the pairs within the gate, nearest first (ties: the first track, then the first detection)
    pairs = sorted((d, p) for p, d in enumerate(dist.ravel().tolist()) if d <= gate_m and d < math.inf)
    free_track, free_detection = [True] * k, [True] * m
    for _, pair in pairs:
        i, j = divmod(pair, m)
        if free_track[i] and free_detection[j]:
            match[i] = j
            free_track[i] = free_detection[j] = False
    return match


@dataclass(frozen=True, eq=False)
class Observation:
    """What perception says about each neighbour (``neighbors`` order) at one tick.

    ``position`` (k, 2) [m; body frame]: the measured centre where ``measured``, else the
    coasted prediction. ``rho`` (k,) [m] the raw measured centre distance where ``measured``,
    else ``|position|``. ``bearing`` (k,) [rad; body frame]. ``measured`` (k,): seen in the scan
    in use; ``tracked`` (k,): measured or coasting (seen within ``lost_timeout_s``).
    """

    position: np.ndarray
    rho: np.ndarray
    bearing: np.ndarray
    measured: np.ndarray
    tracked: np.ndarray


class Perception:
    """Neighbour tracking for one robot: holds tracks, consumes scans, answers per tick.

    ``predict(velocity, dt)`` moves every track by ``-velocity * dt`` (the robot's own motion);
    ``update(msg, received_at)`` associates a new scan; ``observe(now)`` reports. Times are the
    robot's own clock [s].
    """

    def __init__(self, config: AgentConfig, params: PerceptionParams | None = None):
        self.neighbors = list(config.neighbors)
        k = len(self.neighbors)
        self.params = params if params is not None else PerceptionParams.from_config(config)
        self.gate_m = float(config.gate_m)
        self.lost_timeout_s = float(config.lost_timeout_s)
        guess = np.asarray(config.guess_m, dtype=float).reshape(-1, 2)
        if len(guess) != k:
            raise ValueError(f"robot {config.robot}: {len(guess)} guesses for {k} neighbours; give one per neighbour")
        self.track = guess.copy()
        self.guess = guess.copy()
        self._ever_seen = np.zeros(k, dtype=bool)
        self.last_seen = np.full(k, -np.inf)
        self._first_scan_at: float | None = None
        self._index = {j: n for n, j in enumerate(self.neighbors)}
        self._meas_pos = np.zeros((k, 2))
        self._meas_rho = np.zeros(k)
        self._measured = np.zeros(k, dtype=bool)
        self._suspect = np.zeros((k, 2))
        self._has_suspect = np.zeros(k, dtype=bool)
        self._neighbor_velocity = np.zeros((k, 2))  # v_j [m/s; body frame], smoothed
        self._ego_since = np.zeros((k, 2))  # own displacement since j was last measured [m]
        self._geometry: ScanGeometry | None = None
        self.last_circles: Circles = NO_CIRCLES
        self.mode = config.perception

    def predict(self, velocity: np.ndarray, dt: float) -> None:
        """Coast every track by its relative motion: ``track += (v_j - velocity) * dt``.

        ``velocity`` (2,) [m/s; body frame] the robot's last command, ``dt`` [s; own clock];
        ``v_j`` each neighbour's own velocity as estimated from its recent measurements (zero
        until it has been measured twice). In a formation moving as one body the relative
        positions then stay put, and a neighbour standing still is coasted by the robot's own
        motion alone.
        """
        if dt > 0:
            own = np.asarray(velocity, dtype=float) * dt
            step = self._neighbor_velocity * dt - own
            self.track += step
            self._suspect += step
            self._ego_since += own

    def update(self, msg: ScanInput, received_at: float) -> None:
        """Consume a new scan received at ``received_at`` [s; own clock]."""
        if isinstance(msg, RangeBearingReading):
            self._update_ideal(msg, received_at)
        elif self.mode == "paper":
            self._update_paper(msg, received_at)
        else:
            self._update_lidar(msg, received_at)

    def _update_paper(self, msg: LidarSweep, received_at: float) -> None:
        """The paper's reading: the nearest return aimed at each neighbour's housing plus its radius, spikes included."""
        ranges = np.asarray(msg.ranges, dtype=float)
        geo = self._geometry
        if geo is None or geo.key != (msg.angle_min, msg.angle_increment, len(ranges)):
            geo = self._geometry = ScanGeometry(msg.angle_min, msg.angle_increment, len(ranges))
        R = self.params.sensor_radius_m
        valid = (ranges >= self.params.min_range_m) & (ranges <= self.params.max_range_m)
        r = np.where(valid, ranges, np.inf)
        px, py = np.where(valid, ranges * geo.cos, np.inf), np.where(valid, ranges * geo.sin, np.inf)  # [m; body frame]
        beam_angle = msg.angle_min + geo.increment * np.arange(geo.beams)
        measured = np.zeros(len(self.neighbors), dtype=bool)
        for n, (tx, ty) in enumerate(self.track):
            near = np.hypot(px - tx, py - ty) <= self.gate_m
            if not near.any():
                continue
            # the beams aimed at the housing, returning on it or in front of it: their nearest
            # return, whatever it came from
            half = math.asin(min(1.0, R / max(math.hypot(tx, ty), R)))
            off = np.abs((beam_angle - math.atan2(ty, tx) + math.pi) % (2 * math.pi) - math.pi)
            aimed = near & (off <= half) & (np.hypot(px - tx, py - ty) <= 2.0 * R + self.params.validate_m)
            cand = np.flatnonzero(aimed if aimed.any() else near)
            b = int(cand[np.argmin(r[cand])])
            dist = r[b] + R
            pos = (dist * geo.cos[b], dist * geo.sin[b])
            self.track[n] = pos
            self._meas_pos[n] = pos
            self._meas_rho[n] = dist
            self.last_seen[n] = received_at
            measured[n] = True
        self._measured = measured
        self._has_suspect = np.zeros_like(measured)

    def _update_lidar(self, msg: LidarSweep, received_at: float) -> None:  # noqa: C901 - one scan's association steps in the order they run, each a branch on what the scan held
        if self._first_scan_at is None:
            self._first_scan_at = received_at
        ranges = msg.ranges
        geo = self._geometry
        if geo is None or geo.key != (msg.angle_min, msg.angle_increment, len(ranges)):
            geo = self._geometry = ScanGeometry(msg.angle_min, msg.angle_increment, len(ranges))
        circles = detect_circles(ranges, geo, self.params, near=self.track, near_radius_m=self.gate_m)
        self.last_circles = circles
        match = associate(self.track, circles.centers, self.gate_m)
        hit = match >= 0
        if not hit.any():
            self._measured = hit
            self._has_suspect = np.zeros_like(hit)
            self._reacquire(ranges, geo, received_at, hit, circles.centers[:0])
            return
        # validation: a neighbour tracked a moment ago cannot jump; a measurement far from its
        # prediction is held back once (a glitch, e.g. most of a housing's beams off the chassis)
        # and taken when the next scan confirms it (per neighbour, in floats: a robot has a few)
        centers: list[list[float]] = circles.centers.tolist()
        track: list[list[float]] = self.track.tolist()
        held: list[list[float]] = self._suspect.tolist()
        last_seen: list[float] = self.last_seen.tolist()
        had_suspect: list[bool] = self._has_suspect.tolist()
        k = len(track)
        use = [False] * k
        has_suspect = [False] * k
        for n, j in enumerate(match.tolist()):
            if j < 0:
                continue
            cx, cy = centers[j]
            age = received_at - last_seen[n]
            limit = self.params.validate_m + self.params.validate_speed_m_s * age
            tx, ty = track[n]
            if math.hypot(cx - tx, cy - ty) > limit and age <= self.lost_timeout_s:  # a suspect
                sx, sy = held[n]
                if had_suspect[n] and math.hypot(cx - sx, cy - sy) <= limit:  # confirmed
                    use[n] = True
                else:
                    has_suspect[n] = True
                self._suspect[n] = cx, cy
            else:
                use[n] = True
        self._has_suspect = np.array(has_suspect)
        self._measured = np.array(use)
        if any(use):
            self._learn_velocity(use, centers, match, received_at)
            rho: list[float] = circles.rho.tolist()
            for n, j in enumerate(match.tolist()):
                if use[n]:
                    self.track[n] = centers[j]
                    self._meas_pos[n] = centers[j]
                    self._meas_rho[n] = rho[j]
                    self.last_seen[n] = received_at
                    self._ever_seen[n] = True
        self._reacquire(ranges, geo, received_at, hit, circles.centers[match[hit]])

    def _reacquire(
        self, ranges: np.ndarray, geo: ScanGeometry, received_at: float, hit: np.ndarray, taken: np.ndarray
    ) -> None:
        """Search for every lost neighbour (not seen for ``lost_timeout_s``) around its last
        measured position and its a-priori guess; a circle found becomes its predicted position.

        ``hit`` the neighbours matched in this scan, ``taken`` (m, 2) [m; body frame] the circles
        they took. Kept apart from the ordinary tracking above: it runs only while a track is lost.
        """
        # a neighbour never seen (its guess outside the gate) counts as lost since the first scan
        first = received_at if self._first_scan_at is None else self._first_scan_at
        seen, ever, gone = self.last_seen.tolist(), self._ever_seen.tolist(), hit.tolist()
        if not any(
            received_at - (t if e else first) - self.lost_timeout_s > 0 and not h for t, e, h in zip(seen, ever, gone)
        ):
            return  # nothing lost (the usual case: the same test as below, in floats)
        lost_for = received_at - np.where(self._ever_seen, self.last_seen, first) - self.lost_timeout_s
        lost = (lost_for > 0) & ~hit
        if not lost.any():
            return
        self._neighbor_velocity[lost] = 0.0  # a lost track no longer drifts on an old velocity estimate
        last = np.where(self._ever_seen[:, None], self._meas_pos, self.guess)  # never measured: the guess only
        expected = self._expected_from_shape(~lost & self._ever_seen)
        if expected is not None:  # the shape says where: the last position and the guess may be stale
            last = np.where(lost[:, None], expected, last)
        anchors = np.concatenate([last[lost], self.guess[lost]])
        gate = np.minimum(self.gate_m + REACQUIRE_GROWTH_M_S * lost_for[lost], REACQUIRE_GATE_M)
        circles = detect_circles(ranges, geo, self.params, near=anchors, near_radius_m=float(gate.max()))
        centers = circles.centers
        if len(taken) and len(centers):
            free = np.min(np.hypot(*(centers[:, None, :] - taken[None, :, :]).transpose(2, 0, 1)), axis=1) > self.gate_m
            centers = centers[free]
        if not len(centers):
            return
        idx = np.flatnonzero(lost)
        # distance of each circle from the nearer of each lost neighbour's two anchors
        d_last = np.hypot(*(centers[None, :, :] - last[idx][:, None, :]).transpose(2, 0, 1))
        d_guess = np.hypot(*(centers[None, :, :] - self.guess[idx][:, None, :]).transpose(2, 0, 1))
        cost = d_last if expected is not None else np.minimum(d_last, d_guess)
        cost[cost > gate[:, None]] = np.inf
        for _ in range(min(len(idx), len(centers))):
            pair = int(np.argmin(cost))
            a, c = divmod(pair, len(centers))
            if cost[a, c] == np.inf:
                break
            self.track[idx[a]] = centers[c]
            cost[a, :] = np.inf
            cost[:, c] = np.inf

    def _expected_from_shape(self, known: np.ndarray) -> np.ndarray | None:
        """Where every neighbour should be (k, 2) [m; body frame] if the formation kept its shape,
        from the neighbours in ``known`` (tracked now): the a-priori guess turned and scaled about
        this robot by the similarity that best maps the known neighbours' guesses onto their
        tracks (a formation that turned or scaled since the guess was made moves its lost members
        with it). None without a known neighbour."""
        if not known.any():
            return None
        g = self.guess[:, 0] + 1j * self.guess[:, 1]
        t = self.track[known, 0] + 1j * self.track[known, 1]
        gk = g[known]
        z = complex(np.sum(np.conj(gk) * t) / np.sum(np.abs(gk) ** 2))
        w = z * g
        return np.column_stack([w.real, w.imag])

    def _learn_velocity(
        self, use: list[bool], centers: list[list[float]], match: np.ndarray, received_at: float
    ) -> None:
        """Update ``v_j`` of the neighbours measured now (``use``; neighbour ``n`` at ``centers[match[n]]``)
        from their last measured position."""
        window = self.params.velocity_window_s
        beta = self.params.velocity_smoothing
        last_seen: list[float] = self.last_seen.tolist()
        for n, j in enumerate(match.tolist()):
            if not use[n]:
                continue
            dt = received_at - last_seen[n]
            if dt > 1e-3 and dt <= window:
                cx, cy = centers[j]
                mx, my = self._meas_pos[n].tolist()
                ex, ey = self._ego_since[n].tolist()
                vx, vy = self._neighbor_velocity[n].tolist()
                vx += beta * ((cx - mx + ex) / dt - vx)
                vy += beta * ((cy - my + ey) / dt - vy)
                self._neighbor_velocity[n] = vx, vy
            else:
                self._neighbor_velocity[n] = 0.0
            self._ego_since[n] = 0.0

    def _update_ideal(self, msg: RangeBearingReading, received_at: float) -> None:
        rho = msg.ranges.astype(float)
        bearing = msg.bearings.astype(float)
        measured = np.zeros(len(self.neighbors), dtype=bool)
        for n, j in enumerate(msg.neighbors):
            slot = self._index.get(j)
            if slot is None or not (rho[n] > 0 and math.isfinite(rho[n]) and math.isfinite(bearing[n])):
                continue
            pos = (rho[n] * math.cos(bearing[n]), rho[n] * math.sin(bearing[n]))
            self.track[slot] = pos
            self._meas_pos[slot] = pos
            self._meas_rho[slot] = rho[n]
            self.last_seen[slot] = received_at
            measured[slot] = True
        self._measured = measured

    def observe(self, now: float) -> Observation:
        """Every neighbour's state at ``now`` [s; own clock]."""
        tracked = (now - self.last_seen) <= self.lost_timeout_s
        measured = self._measured & tracked
        position = np.where(measured[:, None], self._meas_pos, self.track)
        rho = np.where(measured, self._meas_rho, np.hypot(position[:, 0], position[:, 1]))
        bearing = np.arctan2(position[:, 1], position[:, 0])
        return Observation(position, rho, bearing, measured, tracked)
