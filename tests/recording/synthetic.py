"""Synthetic runs with known answers, written through McapRecorder.

The paper's square (4 robots, edges 1-2, 2-3, 2-4, 1-4, 3-4) is placed rotated and offset in the
world. Until ``settle_at`` the shape is 10 % too large (shape error 0.1 m on the sides); from
``settle_at`` on it is exact and its centroid moves ``drift_m`` along +x, linearly, to the end.
Telemetry reports known per-edge errors and the true discrepancy as mu-hat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from phalanx.recording import McapRecorder
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import RobotSpec, Scenario, ScenarioFile, scenario_to_json
from phalanx.wire import keys
from phalanx.wire.messages import (
    OperatorCommand,
    Scan,
    Telemetry,
    Truth,
    VelocityCommand,
    WorldMeta,
    pack_f32,
)

FLEET = "paper"
BIASES = (0.004, -0.002, 0.001, 0.003)
ORIGIN = np.array([2.0, 1.0])
THETA = 0.3


def scenario(biases=BIASES, scale_errors=(0.0, 0.0, 0.0, 0.0)) -> Scenario:
    robots = [
        RobotSpec(id=i + 1, range_bias_m=b, range_scale_error=s) for i, (b, s) in enumerate(zip(biases, scale_errors))
    ]
    return resolve(ScenarioFile(robots=robots))


def tel_error(robot: int, neighbor: int) -> float:
    """The error robot ``robot`` reports for ``neighbor`` (known, distinct per pair) [m]."""
    return 0.001 * robot + 0.0001 * neighbor


@dataclass
class Run:
    scenario: Scenario
    truth_t: np.ndarray
    positions: np.ndarray
    messages: list = field(default_factory=list)  # (log_time_ns, key, msg)

    def write(self, rec: McapRecorder) -> None:
        for ns, key, msg in self.messages:
            rec.write(key, msg, ns)


def world_positions(
    scn: Scenario,
    t: float,
    settle_at: float,
    T: float,
    drift_m: float,
    scale_fn=None,
    spin: float = 0.0,
    reflect: bool = False,
) -> np.ndarray:
    shape = scn.shape_positions()
    if reflect:
        shape = shape * np.array([1.0, -1.0])
    if spin and t >= settle_at:
        a = spin * (t - settle_at) * (-1.0 if reflect else 1.0)
        shape = shape @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]).T
    c, s = math.cos(THETA), math.sin(THETA)
    R = np.array([[c, -s], [s, c]])
    if scale_fn is not None:
        k = scale_fn(t)
    else:
        k = 1.1 if t < settle_at - 1e-9 else 1.0
    drift = 0.0 if t < settle_at else drift_m * (t - settle_at) / (T - settle_at)
    return (k * shape) @ R.T + ORIGIN + np.array([drift, 0.0])


def build(  # noqa: C901 - one optional part of a synthetic recording per branch
    scn: Scenario | None = None,
    *,
    T: float = 13.0,
    settle_at: float = 3.0,
    drift_m: float = 0.5,
    truth_hz: float = 20.0,
    tick_hz: float = 5.0,
    epoch_ns: int = 0,
    truth_latency_ns: int = 0,
    scans: bool = True,
    lose: tuple[int, int, int] = (3, 2, 10),
    op_messages: list[tuple[float, OperatorCommand]] = (),
    scale_fn=None,
    spin: float = 0.0,
    reflect: bool = False,
) -> Run:
    """Messages of a synthetic run; ``lose = (robot, neighbor, ticks)``: that robot does not track
    that neighbour for its first ``ticks`` ticks; ``spin`` [rad/s; shape frame] turns the shape about
    its centroid from ``settle_at`` on; ``reflect`` mirrors the shape (a flipped formation)."""
    scn = scn or scenario()
    n = scn.n
    msgs = []
    truth_t = np.round(np.arange(0.0, T + 1e-9, 1.0 / truth_hz), 9)
    pos_all = []
    v_drift = drift_m / (T - settle_at)
    for k, t in enumerate(truth_t):
        p = world_positions(scn, t, settle_at, T, drift_m, scale_fn, spin, reflect)
        pos_all.append(p)
        v = np.zeros((n, 2))
        if t >= settle_at:
            v[:, 0] = v_drift
        msg = Truth(
            stamp=float(t),
            positions=pack_f32(p.ravel()),
            headings=pack_f32(np.linspace(0, 1, n)),
            velocities=pack_f32(v.ravel()),
            dropped=k // 100,
        )
        msgs.append((epoch_ns + int(round(t * 1e9)) + truth_latency_ns, keys.truth(FLEET), msg))
    for t in (0.0, 5.0, 10.0):
        meta = WorldMeta(fleet=FLEET, stamp=t, sensor=scn.sensor, scenario_json=scenario_to_json(scn))
        msgs.append((epoch_ns + int(t * 1e9), keys.world_meta(FLEET), meta))
    ticks = np.round(np.arange(0.0, T + 1e-9, 1.0 / tick_hz), 9)
    for r in scn.robots:
        i = r.id
        est = {}
        for (a, b), (ea, eb) in zip(scn.edges, scn.estimates):
            if a == i:
                est[b] = ea
            elif b == i:
                est[a] = eb
        for k, t in enumerate(ticks):
            stamp = float(1000.0 * i + 1.01 * t)
            p = world_positions(scn, t, settle_at, T, drift_m, scale_fn, spin, reflect)
            ranges, errors, muhat, tracked = [], [], [], []
            for j in r.neighbors:
                D = float(np.linalg.norm(p[i - 1] - p[j - 1]))
                ranges.append(D * (1 + r.range_scale_error) + r.range_bias_m)
                errors.append(tel_error(i, j))
                rj = scn.robots[j - 1]
                mu = D * (r.range_scale_error - rj.range_scale_error) + r.range_bias_m - rj.range_bias_m
                muhat.append(mu if est[j] and t >= settle_at else 0.0)
                tracked.append(not (i == lose[0] and j == lose[1] and k < lose[2]))
            tel = Telemetry(
                robot=i,
                seq=k,
                stamp=stamp,
                tick_period=0.2,
                compute_time=0.001 * i,
                scan_seq=k,
                scan_age=0.01,
                neighbors=list(r.neighbors),
                ranges=pack_f32(ranges),
                bearings=pack_f32(np.zeros(len(ranges))),
                errors=pack_f32(errors),
                muhat=pack_f32(muhat),
                estimates=[est[j] for j in r.neighbors],
                tracked=tracked,
                scale=1.0,
                vx=0.01 * i,
                vy=-0.01 * i,
                received={f"scan/{i}": k + 1, f"op/{i}": k // 5},
                dropped=i if k > 20 else 0,
            )
            ns = epoch_ns + int(round(t * 1e9)) + 1000 * i
            msgs.append((ns, keys.telemetry(FLEET, i), tel))
            msgs.append(
                (ns + 1, keys.cmd(FLEET, i), VelocityCommand(robot=i, seq=k, stamp=stamp, vx=0.01 * i, vy=-0.01 * i))
            )
            if scans and k % 10 == 0:
                scan = Scan(
                    robot=i,
                    seq=k,
                    stamp=float(t),
                    angle_min=0.0,
                    angle_increment=2 * math.pi / 8,
                    sweep_period=0.2,
                    ranges=pack_f32(np.linspace(0.5, 1.2, 8)),
                )
                msgs.append((ns + 2, keys.scan(FLEET, i), scan))
    for t, op in op_messages:
        msgs.append((epoch_ns + int(round(t * 1e9)) + 5, keys.op(FLEET, op.robot), op))
    msgs.sort(key=lambda m: m[0])
    return Run(scenario=scn, truth_t=truth_t, positions=np.stack(pos_all), messages=msgs)


def record(path, run: Run, **kwargs) -> None:
    with McapRecorder(path, FLEET, **kwargs) as rec:
        run.write(rec)
