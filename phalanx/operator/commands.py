"""From a body-frame shape motion to each robot's own operator command (no I/O).

The operator knows only the desired shape, the graph and the limits (no robot's truth): from a
scenario file, or learned from the running fleet's :class:`~phalanx.wire.messages.FleetShape`
(:meth:`OperatorModel.from_fleet_shape`). For a :class:`ShapeMotion` it computes every robot's
minimum-norm motion parameters at the desired shape (:func:`phalanx.core.motion.motion_basis`)
and wraps them in one :class:`~phalanx.wire.messages.OperatorCommand` per robot.
:func:`within_limits` refuses (or clamps) a motion beyond the limits before anything is sent,
with the fleet's one :class:`~phalanx.core.limits.Limits` (``OperatorModel.limits``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import msgspec
import numpy as np

from phalanx.core.limits import Limits
from phalanx.core.motion import motion_basis, motion_from_sigmas, scale_ramp
from phalanx.errors import InputError, LimitError, ShapeError
from phalanx.scenario.limits import LimitsSpec
from phalanx.scenario.schema import RotateStep, ScaleStep, Scenario, ScriptStep, StopStep, TranslateStep
from phalanx.wire.messages import FleetShape, OperatorCommand, pack_f32, unpack_f32

__all__ = ["LimitError", "OperatorModel", "ScriptTimeline", "ShapeMotion", "apply_step", "clamped", "within_limits"]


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

    def translated(self, vx: float, vy: float) -> ShapeMotion:
        return replace(self, vx=vx, vy=vy, label=f"translate {vx:g} {vy:g}")

    def rotated(self, omega: float) -> ShapeMotion:
        return replace(self, omega=omega, label=f"rotate {math.degrees(omega):g} deg/s")

    def stopped(self) -> ShapeMotion:
        return replace(self, vx=0.0, vy=0.0, omega=0.0, label="stop")

    def scaling(self, now_scale: float, factor: float, over_s: float) -> ShapeMotion:
        if factor <= 0:
            raise InputError(f"scale factor {factor!r} must be greater than zero")
        if over_s <= 0:
            return replace(self, scale=factor, scale_target=factor, scale_rate=0.0, label=f"scale {factor:g}")
        rate = (factor - now_scale) / over_s
        return replace(
            self, scale=now_scale, scale_target=factor, scale_rate=rate, label=f"scale {factor:g} over {over_s:g} s"
        )


class OperatorModel:
    """Computes every robot's :class:`OperatorCommand` for a shape motion.

    Built from a resolved scenario (its shape, graph and limits only) or, with
    :meth:`from_fleet_shape`, from what the running fleet publishes.
    """

    def __init__(self, scenario: Scenario):
        self._setup(
            scenario.fleet,
            [r.id for r in scenario.robots],
            scenario.edges,
            scenario.shape_positions(),
            Limits.of(scenario.limits),
            scenario.source,
        )

    @classmethod
    def from_fleet_shape(cls, msg: FleetShape) -> OperatorModel:
        """The model of the fleet that published ``msg`` (ids 1..n, its edges, shape and limits).

        Raises ``InputError`` if the message does not describe a fleet the operator can drive."""
        model = cls.__new__(cls)
        n = len(msg.robots)
        if msg.robots != list(range(1, n + 1)):
            raise InputError(f"the fleet's shape names robots {msg.robots}; expected ids 1..{n}")
        shape = unpack_f32(msg.shape)
        if shape.size != 2 * n or unpack_f32(msg.distances).size != len(msg.edges):
            raise InputError(f"the fleet's shape has {shape.size} coordinates for {n} robots; the world is broken")
        try:
            limits = Limits.of(msgspec.convert(msg.limits, LimitsSpec))
        except msgspec.ValidationError as exc:
            raise InputError(
                f"the fleet's limits do not decode ({exc}); is the world a different Phalanx version?"
            ) from None
        model._setup(msg.fleet, list(msg.robots), msg.edges, shape.reshape(n, 2), limits, msg.source)
        return model

    def _setup(
        self,
        fleet: str,
        robot_ids: list[int],
        edges_ids: Iterable[Sequence[int]],
        positions: np.ndarray,
        limits: Limits,
        source: str,
    ) -> None:
        self.fleet = fleet
        self.robot_ids = list(robot_ids)
        self.edges = [(int(a), int(b)) for a, b in edges_ids]
        self.positions = np.asarray(positions, dtype=float)
        self.limits = limits
        self.source = source
        edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2) - 1
        try:
            self._basis = motion_basis(edges, self.positions)
        except (ShapeError, ValueError, np.linalg.LinAlgError) as exc:
            raise InputError(f"the fleet's shape cannot be driven: {exc}") from None
        self._neighbors = []
        for i, ks in enumerate(self._basis.edge_index):
            self._neighbors.append([int(edges[k][1] if edges[k][0] == i else edges[k][0]) + 1 for k in ks])

    def mismatch(self, other: OperatorModel) -> str | None:
        """Why ``other`` (e.g. the running fleet) is not this fleet, or None if it is the same
        (fleet name, robot ids, edges, shape within 1 mm, limits)."""
        if other.fleet != self.fleet:
            return f"fleet {self.fleet!r}, but the running fleet is {other.fleet!r}"
        if other.robot_ids != self.robot_ids:
            return f"{len(self.robot_ids)} robots, but the running fleet has {len(other.robot_ids)}"
        if sorted(map(sorted, other.edges)) != sorted(map(sorted, self.edges)):
            return f"edges {self.edges}, but the running fleet has {other.edges}"
        gap = float(np.max(np.abs(other.positions - self.positions)))
        if gap > 1e-3:
            return f"a shape {gap * 1000:.0f} mm away from the running fleet's"
        if other.limits != self.limits:
            return f"limits {self.limits}, but the running fleet has {other.limits}"
        return None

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
        heard = {
            robot - 1: (unpack_f32(c.sigma_translation), unpack_f32(c.sigma_rotation)) for robot, c in commands.items()
        }
        found = motion_from_sigmas(self._basis, heard)
        if found is None:
            return None
        vx, vy, omega = found
        newest = max(commands.values(), key=lambda c: c.seq)
        return ShapeMotion(
            vx=_clean(vx),
            vy=_clean(vy),
            omega=_clean(omega),
            scale=newest.scale,
            scale_target=newest.scale_target,
            scale_rate=newest.scale_rate,
            label=newest.label or "stop",
        )


def within_limits(
    motion: ShapeMotion, limits: Limits, *, clamp: bool = False, from_scale: float | None = None
) -> ShapeMotion:
    """``motion`` if it is finite and within ``limits``; else a :class:`LimitError` naming the
    limit (:meth:`Limits.check`), or with ``clamp`` the nearest motion within them
    (:meth:`Limits.clamp`: speed and turn rate cut down, the scale target kept in range, a ramp
    too fast for ``max_scale_rate`` made longer, its label marked ``(clamped)``).
    ``from_scale``: the scale in force before ``motion``; a motion whose scale differs from it
    jumps at once (``scale F --over 0``), which the scale rate limit refuses.

    Non-finite values are always refused (an :class:`InputError`), never clamped.
    """
    for name in ("vx", "vy", "omega", "scale", "scale_target", "scale_rate"):
        value = getattr(motion, name)
        if not math.isfinite(value):
            raise InputError(f"{name} = {value!r} is not a finite number; give a number")
    if not clamp:
        limits.check(motion, from_scale)
        return motion
    return clamped(motion, limits, from_scale)


def clamped(motion: ShapeMotion, limits: Limits, from_scale: float | None = None) -> ShapeMotion:
    """``motion`` cut down to ``limits`` (:meth:`Limits.clamp`); the label says so if anything was cut."""
    values = limits.clamp(motion, from_scale)
    if values == (motion.vx, motion.vy, motion.omega, motion.scale, motion.scale_target, motion.scale_rate):
        return motion
    base = motion.label.removesuffix(" (clamped)")
    if base.startswith("translate "):  # the label says what is executed
        base = f"translate {values.vx:g} {values.vy:g}"
    elif base.startswith("rotate "):
        base = f"rotate {math.degrees(values.omega):g} deg/s"
    return ShapeMotion(*values, label=f"{base} (clamped)")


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
