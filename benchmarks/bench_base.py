"""The PI base alone: how one robot's wheel-speed loop executes a steady command.

Drives one base (``world.base = "pi"``: ``phalanx.world.kinematics.wheel_loop_run``, the step
the world takes on every physics tick) from rest with a steady command for ``--duration``
seconds, for commands from 0.5 mm/s to 5 cm/s, and prints per command

- the fraction of time the robot moves (1: it slides; less: it stick-slips),
- its mean speed over the command, from the first breakaway on (before it the robot stands while
  the integrator winds the drive up to the breakaway; that wait is printed too),
- the stick-slip period and the peak speed of a slip,

beside the dead-zone base (``world.base = "deadzone"``), which moves only at 1.5 cm/s or more.
The commands run side by side as robots of one vectorised call (robots step together as they
step alone; tests/world/test_wheel_loop.py checks that).

    .venv/bin/python benchmarks/bench_base.py [--duration 300] [--kp 0.5] [--ki 5] [--kinetic 0.010] [--stribeck 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from phalanx.scenario.schema import WheelLoopSpec, WorldSpec
from phalanx.world.kinematics import WheelLoop, WheelLoopState, wheel_loop_run

COMMANDS_MM_S = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 50.0)
RATE_HZ = 200.0
NEVER = 2**62


def main() -> None:
    spec = WheelLoopSpec()
    world = WorldSpec()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0, help="seconds per command [s]")
    ap.add_argument("--kp", type=float, default=spec.kp, help="proportional gain [-]")
    ap.add_argument("--ki", type=float, default=spec.ki_per_s, help="integral gain [1/s]")
    ap.add_argument("--tau", type=float, default=spec.motor_time_constant_s, help="motor time constant [s]")
    ap.add_argument("--breakaway", type=float, default=world.friction_deadzone_m_s, help="static friction [m/s]")
    ap.add_argument("--kinetic", type=float, default=0.010, help="kinetic friction [m/s] (the examples' 1 cm/s)")
    ap.add_argument("--stribeck", type=float, default=spec.stribeck_speed_m_s, help="Stribeck width [m/s], 0: none")
    args = ap.parse_args()

    loop = WheelLoop(
        kp=args.kp,
        ki=args.ki,
        tau=args.tau,
        static=args.breakaway,
        kinetic=args.kinetic,
        stribeck=args.stribeck,
        max_speed=world.max_speed_m_s,
        dt=1.0 / RATE_HZ,
    )
    u = np.array(COMMANDS_MM_S) / 1000.0
    n = len(u)
    command = np.column_stack([u, np.zeros(n)])
    ticks = round(args.duration * RATE_HZ)
    _, v = wheel_loop_run(WheelLoopState.at_rest(n), command, loop, 1, ticks, np.full(n, NEVER))
    speed = v[:, :, 0]  # (ticks, n) [m/s] along the command
    print(
        f"PI base: kp {loop.kp:g}, ki {loop.ki:g}/s, motor {loop.tau:g} s, breakaway {loop.static * 1000:g} mm/s, "
        f"kinetic {loop.kinetic * 1000:g} mm/s, Stribeck width {loop.stribeck * 1000:g} mm/s; "
        f"{RATE_HZ:g} Hz, {args.duration:g} s per command, from rest"
    )
    print(
        f"{'command [mm/s]':>15s} {'moving [%]':>11s} {'mean/command':>13s} {'first slip [s]':>15s} "
        f"{'slip period [s]':>16s} {'peak [mm/s]':>12s} {'dead-zone base: mean/command':>29s}"
    )
    for i, ui in enumerate(u):
        moving = speed[:, i] > 0
        if not moving.any():
            print(f"{ui * 1000:15.1f} {'0':>11s} {'0':>13s} {'never':>15s}")
            continue
        first = int(np.argmax(moving))
        starts = np.flatnonzero(moving[1:] & ~moving[:-1]) + 1
        period = f"{np.diff(starts).mean() / RATE_HZ:.2f}" if len(starts) > 1 else "slides"
        mean = speed[first:, i].mean() / ui
        deadzone = 1.0 if ui >= loop.static else 0.0
        print(
            f"{ui * 1000:15.1f} {moving[first:].mean() * 100:11.1f} {mean:13.4f} {first / RATE_HZ:15.2f} "
            f"{period:>16s} {speed[first:, i].max() * 1000:12.1f} {deadzone:29.0f}"
        )
    print(
        "moving: share of the ticks from the first breakaway on with the wheels turning; mean/command: the mean speed "
        "over the same ticks; slip period: the mean time between breakaways ('slides': it never sticks again)"
    )


if __name__ == "__main__":
    main()
