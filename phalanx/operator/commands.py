"""From a body-frame shape motion to each robot's own operator command (no I/O).

The operator knows only the desired shape and graph (no robot's truth). For a
:class:`ShapeMotion` it computes every robot's minimum-norm motion parameters at the desired
shape (:func:`phalanx.core.motion.motion_basis`) and wraps them in one
:class:`~phalanx.wire.messages.OperatorCommand` per robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from phalanx.core.motion import motion_basis, motion_from_sigmas, scale_ramp
from phalanx.errors import InputError
from phalanx.scenario import RotateStep, ScaleStep, Scenario, ScriptStep, StopStep, TranslateStep
from phalanx.wire.messages import OperatorCommand, pack_f32, unpack_f32


@dataclass(frozen=True)
class ShapeMotion:
    """The commanded motion of the shape, in the shape's own frame.

    ``vx``, ``vy`` centroid velocity [m/s; shape frame], ``omega`` angular velocity about the
    centroid [rad/s], ``scale`` the scale factor now, ramping to ``scale_target`` at
    ``scale_rate`` [1/s] (signed; 0 when not ramping).
    """

    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0
    scale: float = 1.0
    scale_target: float = 1.0
    scale_rate: float = 0.0
    label: str = "stop"

    def scale_at(self, dt: float) -> float:
        """The scale ``dt`` seconds after this motion was commanded (:func:`scale_ramp`)."""
        return scale_ramp(self.scale, self.scale_target, self.scale_rate, dt)[0]

    def translated(self, vx: float, vy: float) -> "ShapeMotion":
        return replace(self, vx=vx, vy=vy, label=f"translate {vx:g} {vy:g}")

    def rotated(self, omega: float) -> "ShapeMotion":
        return replace(self, omega=omega, label=f"rotate {math.degrees(omega):g} deg/s")

    def stopped(self) -> "ShapeMotion":
        return replace(self, vx=0.0, vy=0.0, omega=0.0, label="stop")

    def scaling(self, now_scale: float, factor: float, over_s: float) -> "ShapeMotion":
        if factor <= 0:
            raise InputError(f"scale factor {factor!r} must be greater than zero")
        if over_s <= 0:
            return replace(self, scale=factor, scale_target=factor, scale_rate=0.0, label=f"scale {factor:g}")
        rate = (factor - now_scale) / over_s
        return replace(self, scale=now_scale, scale_target=factor, scale_rate=rate, label=f"scale {factor:g} over {over_s:g} s")


class OperatorModel:
    """Computes every robot's :class:`OperatorCommand` for a shape motion."""

    def __init__(self, scenario: Scenario):
        self.fleet = scenario.fleet
        edges = scenario.edge_index()
        self.robot_ids = [r.id for r in scenario.robots]
        self._basis = motion_basis(edges, scenario.shape_positions())
        self._neighbors = []
        for i, ks in enumerate(self._basis.edge_index):
            self._neighbors.append([int(edges[k][1] if edges[k][0] == i else edges[k][0]) + 1 for k in ks])

    def neighbors(self, robot: int) -> list[int]:
        """Robot ``robot``'s neighbour ids, in the order its sigma arrays use."""
        return list(self._neighbors[robot - 1])

    def command(self, robot: int, motion: ShapeMotion, seq: int) -> OperatorCommand:
        bases = self._basis.sigma_bases(robot - 1, motion.vx, motion.vy, motion.omega)
        return OperatorCommand(
            robot=robot,
            seq=seq,
            neighbors=self.neighbors(robot),
            sigma_translation=pack_f32(bases.translation),
            sigma_rotation=pack_f32(bases.rotation),
            sigma_scaling=pack_f32(bases.scaling),
            scale=float(motion.scale),
            scale_target=float(motion.scale_target),
            scale_rate=float(motion.scale_rate),
            label=motion.label,
        )

    def commands(self, motion: ShapeMotion, seq: int) -> list[OperatorCommand]:
        """One command per robot, all with the same ``seq``."""
        return [self.command(r, motion, seq) for r in self.robot_ids]

    def motion(self, commands: dict[int, OperatorCommand]) -> ShapeMotion | None:
        """The shape motion that produced ``commands`` (robot id -> command), or None if none fits.

        Translation and rotation come back from the sigmas (:func:`motion_from_sigmas`); the
        scale fields and the label are those of the newest command.
        """
        heard = {robot - 1: (unpack_f32(c.sigma_translation), unpack_f32(c.sigma_rotation))
                 for robot, c in commands.items()}
        found = motion_from_sigmas(self._basis, heard)
        if found is None:
            return None
        vx, vy, omega = found
        newest = max(commands.values(), key=lambda c: c.seq)
        return ShapeMotion(vx=_clean(vx), vy=_clean(vy), omega=_clean(omega), scale=newest.scale,
                           scale_target=newest.scale_target, scale_rate=newest.scale_rate,
                           label=newest.label or "stop")


def _clean(x: float, eps: float = 1e-6) -> float:
    """Round float32 noise away (sigmas travel as float32)."""
    return 0.0 if abs(x) < eps else float(round(x, 6))


def apply_step(motion: ShapeMotion, step: ScriptStep, elapsed_since_motion: float) -> ShapeMotion:
    """The motion after a script step, given how long the previous motion has been in force."""
    match step:
        case TranslateStep(vx_m_s=vx, vy_m_s=vy):
            base = replace(motion, scale=motion.scale_at(elapsed_since_motion))
            return base.translated(vx, vy)
        case RotateStep(omega_deg_s=w):
            base = replace(motion, scale=motion.scale_at(elapsed_since_motion))
            return base.rotated(math.radians(w))
        case ScaleStep(factor=f, over_s=over):
            return motion.scaling(motion.scale_at(elapsed_since_motion), f, over)
        case StopStep():
            base = replace(motion, scale=motion.scale_at(elapsed_since_motion))
            return base.stopped()
    raise InputError(f"unknown script step {step!r}")


class ScriptTimeline:
    """A timed operator script: the motion in force at any time since the script started."""

    def __init__(self, script: list[ScriptStep], initial: ShapeMotion = ShapeMotion()):
        self._times = [0.0]
        self._motions = [initial]
        for step in script:
            t_prev = self._times[-1]
            nxt = apply_step(self._motions[-1], step, step.at_s - t_prev)
            if step.at_s == t_prev:
                self._motions[-1] = nxt
            else:
                self._times.append(float(step.at_s))
                self._motions.append(nxt)

    def change_times(self) -> list[float]:
        """Times [s since start] at which the commanded motion changes (the first is 0)."""
        return list(self._times)

    def segment_at(self, t: float) -> tuple[float, ShapeMotion]:
        """``(start time, motion)`` of the segment in force at ``t``."""
        idx = int(np.searchsorted(self._times, t, side="right")) - 1
        idx = max(idx, 0)
        return self._times[idx], self._motions[idx]

    def motion_at(self, t: float) -> ShapeMotion:
        """The motion in force at ``t``, with its scale evaluated at ``t``."""
        start, motion = self.segment_at(t)
        return replace(motion, scale=motion.scale_at(t - start))
