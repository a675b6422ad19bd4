"""Friction compensation alone: the share of a steady slow command a dead-zone base executes.

Drives a base with the world's command path (``phalanx.world.kinematics``: each command latched
at the first physics tick after it, 100 Hz, and the hard dead-zone: no motion below the
breakaway speed, 1.5 cm/s as on the paper's platform) through a compensator for
``--duration`` seconds of 5 Hz ticks (each tick's length jittered by ``--jitter``, as a
robot's own clock is), and prints the executed fraction ``executed displacement / commanded
displacement`` for steady commands from 0.25 to 14 mm/s, for

- ``leaky`` the first compensator Phalanx shipped (integrate slow commands with a 5 s leak,
  pay one breakaway-speed tick when the owed displacement is worth one),
- ``whole-tick`` ``phalanx.agents.actuation.FrictionCompensator`` with whole-tick pulses
  (``min_pulse_s`` = the period: sigma-delta pulses of 3 mm), the second one, and
- ``pwm`` the same with its default shortest pulse of 20 ms: a slow command is a pulse at the
  breakaway speed as long as the tick's displacement needs, then a stop, starting at a seeded
  random delay within the tick (as the agent sends it).

Then zero-mean noise: the executed displacement of 1.5 mm/s-per-axis white noise over the
same duration, mean and RMS over ``--trials`` draws (a bias shows as a mean far from zero
relative to RMS / sqrt(trials)), beside what a base without friction makes of the same noise
(the commanded displacement), and the largest gap between commanded and executed seen.

    .venv/bin/python benchmarks/bench_friction.py [--duration 300] [--jitter 0.05] [--trials 200]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from phalanx.agents.actuation import Drive, FrictionCompensator
from phalanx.world.kinematics import command_velocity, tick_at_or_before

BREAKAWAY = 0.015  # [m/s]
PERIOD = 0.2  # [s]
PHYSICS_HZ = 100.0  # the world's default physics rate [Hz]
MIN_PULSE = 0.02  # the default shortest pulse [s]
SPEEDS_MM_S = (0.25, 0.5, 1.0, 2.0, 2.8, 5.0, 8.0, 12.0, 14.0)


class LeakyCompensator:
    """The previous design: leaky integrate-and-pay at the breakaway speed (leak 5 s)."""

    def __init__(self, breakaway_m_s: float, period_s: float, leak_s: float = 5.0):
        self.b, self.T, self.leak = breakaway_m_s, period_s, leak_s
        self.owed = np.zeros(2)

    def command(self, u: np.ndarray, dt: float) -> np.ndarray:
        if math.hypot(*u) >= self.b:
            self.owed[:] = 0.0
            return u
        self.owed = self.owed * math.exp(-dt / self.leak) + u * dt
        if math.hypot(*self.owed) < self.b * self.T:
            return np.zeros(2)
        pulse = self.owed / self.T
        self.owed = np.zeros(2)
        return pulse


def drive(comp, commands: np.ndarray, periods: np.ndarray, phase_s: float = 0.00123) -> tuple[np.ndarray, float]:
    """Executed displacement (2,) [m] and the largest |commanded - executed| at the agent's ticks [m].

    Command k is computed with the time since command k-1 (``periods[k-1]``) and held for
    ``periods[k]`` (or, a pulse, from its delay until its stop), as on a robot whose loop ticks on its own
    jittered clock; the base latches each command at the first physics tick strictly after it
    (``PHYSICS_HZ``, the world's rule; a later command before that tick replaces it) and applies
    the world's dead-zone (``command_velocity``)."""
    events: list[tuple[float, tuple[float, float]]] = []
    wants = []
    want = np.zeros(2)
    t, last = phase_s, 0.0
    for u, dt in zip(commands, periods):
        out = comp.command(u, last)
        d = out if isinstance(out, Drive) else Drive(out)
        if d.delay_s > 0.0:  # a stop at the tick, the pulse at its start
            events.append((t, (0.0, 0.0)))
        if d.delay_s < dt:
            events.append((t + d.delay_s, (float(d.velocity[0]), float(d.velocity[1]))))
        if d.delay_s + d.duration_s < dt:
            events.append((t + d.delay_s + d.duration_s, (0.0, 0.0)))
        want = want + u * dt
        t += dt
        wants.append((t, want))
        last = dt
    latched: dict[int, tuple[float, float]] = {}
    for te, (vx, vy) in events:
        latched[tick_at_or_before(te, PHYSICS_HZ) + 1] = command_velocity(vx, vy, 0.0, 1.0, BREAKAWAY)
    ticks = np.array(sorted(latched))
    vel = np.array([latched[k] for k in ticks])
    at_tick = np.vstack([np.zeros(2), np.cumsum(vel[:-1] * (np.diff(ticks) / PHYSICS_HZ)[:, None], axis=0)])
    x, worst = np.zeros(2), 0.0
    for tw, w in wants:
        k_end = tick_at_or_before(tw, PHYSICS_HZ)
        j = int(np.searchsorted(ticks, k_end, side="left")) - 1
        x = np.zeros(2) if j < 0 else at_tick[j] + vel[j] * (k_end - ticks[j]) / PHYSICS_HZ
        worst = max(worst, float(np.linalg.norm(w - x)))
    return x, worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=300.0, help="seconds of ticks per run [s]")
    ap.add_argument("--jitter", type=float, default=0.05, help="relative spread of each tick's length")
    ap.add_argument("--trials", type=int, default=200, help="noise draws")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    ticks = int(args.duration / PERIOD)
    makers = {
        "leaky": lambda: LeakyCompensator(BREAKAWAY, PERIOD),
        "whole-tick": lambda: FrictionCompensator(BREAKAWAY, PERIOD, min_pulse_s=PERIOD),
        "pwm": lambda: FrictionCompensator(BREAKAWAY, PERIOD, MIN_PULSE, np.random.default_rng(args.seed + 1)),
    }
    print(
        f"breakaway {BREAKAWAY * 1000:g} mm/s, {1 / PERIOD:g} Hz, {args.duration:g} s per run, "
        f"tick length jitter +-{args.jitter * 100:g} %, commands latched on {PHYSICS_HZ:g} Hz physics ticks, "
        f"shortest pwm pulse {MIN_PULSE * 1000:g} ms"
    )
    print("executed fraction of a steady command (direction (0.8, 0.6)):")
    print(f"{'command [mm/s]':>15s}" + "".join(f"{n:>13s}" for n in makers))
    direction = np.array([0.8, 0.6])
    for s in SPEEDS_MM_S:
        periods = PERIOD * (1.0 + rng.uniform(-args.jitter, args.jitter, ticks))
        u = np.tile(direction * s / 1000, (ticks, 1))
        want = float(direction @ (u * periods[:, None]).sum(axis=0))
        row = []
        for make in makers.values():
            x, _ = drive(make(), u, periods)
            row.append(float(direction @ x) / want)
        print(f"{s:15.2f}" + "".join(f"{v:13.4f}" for v in row))
    print(f"zero-mean noise (1.5 mm/s per axis, white), {args.trials} draws of {args.duration:g} s:")
    print(f"{'':15s}{'mean x [mm]':>13s}{'mean y [mm]':>13s}{'RMS [mm]':>10s}{'max gap [mm]':>15s}")
    wants = []
    for trial in range(args.trials):
        r = np.random.default_rng([args.seed, trial])
        periods = PERIOD * (1.0 + r.uniform(-args.jitter, args.jitter, ticks))
        wants.append((r.normal(scale=0.0015, size=(ticks, 2)) * periods[:, None]).sum(axis=0))
    wants = np.array(wants) * 1000
    print(
        f"{'no friction':>15s}{wants[:, 0].mean():13.2f}{wants[:, 1].mean():13.2f}"
        f"{math.sqrt((wants**2).sum(axis=1).mean()):10.2f}{'-':>15s}"
    )
    for name, make in makers.items():
        xs, worst = [], 0.0
        for trial in range(args.trials):
            r = np.random.default_rng([args.seed, trial])
            periods = PERIOD * (1.0 + r.uniform(-args.jitter, args.jitter, ticks))
            x, w = drive(make(), r.normal(scale=0.0015, size=(ticks, 2)), periods)
            xs.append(x)
            worst = max(worst, w)
        xs = np.array(xs) * 1000
        print(
            f"{name:>15s}{xs[:, 0].mean():13.2f}{xs[:, 1].mean():13.2f}"
            f"{math.sqrt((xs**2).sum(axis=1).mean()):10.2f}{worst * 1000:15.2f}"
        )
    print(
        "(max gap: largest |commanded - executed| displacement at any tick of any run; the whole-tick "
        f"compensator's books stay within b T / 2 = {BREAKAWAY * PERIOD / 2 * 1000:g} mm, the pwm one's within "
        f"b m / 2 = {BREAKAWAY * MIN_PULSE / 2 * 1000:g} mm; the physics grid's rounding of each pulse, "
        "which neither sees, adds a zero-mean random walk)"
    )


if __name__ == "__main__":
    main()
