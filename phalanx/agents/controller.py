"""One robot's formation controller: the paper's law on its own measurements and its own clock.

For each tracked neighbour ``j`` (``k`` of them, ``config.neighbors`` order), in the robot's
body frame::

    zhat_j  = -position_j / rho_j                  (unit vector from j to this robot)
    e_j     = rho_j - s d_j - [estimates j] muhat_j
    u       = sum_j zhat_j (-kappa e_j + sigma_j)
    muhat_j' = c (rho_j - s d_j - muhat_j)         (edges this robot estimates, when j is measured)

with ``sigma = sigma_translation + s sigma_rotation + s' sigma_scaling`` from the last accepted
:class:`~phalanx.agents.inputs.OperatorInput`. The scale ``s`` ramps on the robot's own clock:
on each accepted command ``s = msg.scale``, then it moves toward ``msg.scale_target`` at
``|msg.scale_rate|`` per second and stops there (:func:`phalanx.core.motion.scale_ramp`); ``s'``
is that signed rate while ramping, else 0. Before any command: ``s = 1``, ``sigma = 0``.

Limits and the dead-man (:meth:`Controller.accept_operator`, :meth:`Controller.scale_at`,
:meth:`Controller.sigma_at`, :meth:`Controller.step`): whatever arrives is clamped to the robot's
``config.limits`` (one :class:`~phalanx.core.limits.Limits`) in value and in rate. The scale
stays in ``[min_scale, max_scale]`` and never changes faster than ``max_scale_rate``: a new
command's ramp starts where this robot's scale is (the first command ever sets it), so a
command that would make the scale jump is executed as a ramp at ``max_scale_rate``. The motion
parameters stay within ``|sigma| <= config.max_sigma_m_s`` and the operator's part of the
command within ``|sum_j zhat_j sigma_j| <= config.max_motion_m_s``, and the sigma in use moves
toward the commanded one by at most ``limits.max_accel_m_s2`` per second (a jump, a stop and a
lapse alike become ramps). So no finite value, however absurd, and no sequence of them reaches
the control law faster or larger than the limits permit.

The shape comes first (:meth:`Controller._shape_first`): a robot follows the operator's motion,
and goes on with its scale ramp, in full only while it tracks every neighbour and every edge it
measures is within ``limits.shape_first_error_m`` of its length, less and less beyond, and not
at all from twice that (its scale ramp then goes on at :data:`SCALE_FOLLOW_MIN` of its rate, so
robots whose scales disagree never wait for each other for good). An edge that far off is
distorted, not biased: its bias estimator waits until it is back, and meanwhile lets its estimate
decay toward zero at its rate ``c`` (an estimate learnt during a disturbance must not hold the
distortion it causes: it froze the square 0.1 m off for good) (not on the paper's robots as
built, ``perception = "paper"``, whose estimators take every reading, chassis spikes included). Commands that disagree from
robot to robot (each robot gets its own ``op/K``) can then distort the shape by about that
much, not by metres, and a stop brings it back. A command is held for
``config.operator_lease_s`` [s; own clock] after it was last heard (the keeper republishes it,
renewing the lease); when the lease lapses sigma ramps to zero and the scale stays where it
is: the shape holds still. The lapse is latched: the lapsed command heard again (a restarted
keeper republishing it) renews nothing and moves nothing; only a newer ``seq`` does.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from phalanx.agents.inputs import OperatorInput
from phalanx.agents.tracker import Observation
from phalanx.core.control import edge_errors, estimator_step, robot_velocity
from phalanx.core.limits import Limits
from phalanx.core.motion import combined_sigma, scale_ramp
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import seq_newer

SCALE_FOLLOW_MIN = 0.2
"""However far the shape is off, a robot's scale ramp goes on at least at this fraction of its rate
(so robots whose scales disagree never wait for each other for good)."""


class OperatorOutcome(enum.Enum):
    """What :meth:`Controller.accept_operator` did with a command."""

    ACCEPTED = "accepted"
    RENEWED = "renewed"  # the command in force heard again: its lease is renewed
    STALE = "stale"  # an older seq than the one in force: a reordered or superseded command
    LATCHED = "latched"  # the command whose lease lapsed, heard again: it stays lapsed (only a newer seq moves)
    MISMATCH = "mismatch"  # wrong robot, neighbour ids or array lengths: to be counted as dropped


@dataclass(frozen=True, eq=False)
class ControlOutput:
    """One control step: ``velocity`` (2,) [m/s; body frame], ``errors`` (k,) e_j [m] (from the
    ranges in use, for every neighbour), ``sigma`` (k,) [m/s], ``scale`` s, ``scale_rate`` s' [1/s]."""

    velocity: np.ndarray
    errors: np.ndarray
    sigma: np.ndarray
    scale: float
    scale_rate: float


class Controller:
    """The control law and bias estimators of robot ``config.robot``.

    State: ``muhat`` (k,) [m] (stays 0 where the robot does not estimate), the operator's sigma
    bases and the scale ramp. Times are the robot's own clock [s].
    """

    def __init__(self, config: AgentConfig):
        self.robot = config.robot
        self.neighbors = list(config.neighbors)
        k = len(self.neighbors)
        for name in ("distances_m", "estimates"):
            if len(getattr(config, name)) != k:
                raise ValueError(
                    f"robot {config.robot}: {name} has {len(getattr(config, name))} entries "
                    f"for {k} neighbours; give one per neighbour"
                )
        self.d = np.asarray(config.distances_m, dtype=float)
        self.estimates = np.asarray(config.estimates, dtype=bool)
        self.kappa = float(config.kappa)
        self.c = float(config.c)
        self.muhat = np.zeros(k)
        self.sigma_basis = np.zeros((3, k))  # translation, rotation, scaling [m/s]
        self.operator_seq = -1
        self.lease_s = float(config.operator_lease_s)
        self.limits = Limits.of(config.limits)
        # the paper's robots as built (perception "paper") feed their estimators every reading,
        # chassis spikes of several centimetres included: the wait would skip those and bias them
        self.estimator_waits = config.perception != "paper"
        self.max_sigma = math.inf if config.max_sigma_m_s is None else float(config.max_sigma_m_s)
        self.max_motion = math.inf if config.max_motion_m_s is None else float(config.max_motion_m_s)
        self.clamped = 0
        self._neighbor_set = set(self.neighbors)
        self._s0 = 1.0
        self._target = 1.0
        self._rate = 0.0
        self._t0: float | None = None
        self._heard: float | None = None  # [s; own clock] the command in force was last heard
        self._lapsed_at: float | None = None
        self._lapsed_scale = 1.0
        self._sigma = np.zeros(k)  # [m/s] the sigma in use, moved toward the commanded one at a bounded rate

    # ------------------------------------------------------------------ operator

    def lease_active(self, now: float) -> bool:
        """Whether the command in force is held at ``now`` [s; own clock] (its lease is live)."""
        return self._heard is not None and now - self._heard <= self.lease_s

    def operator_state(self, now: float) -> str:
        """``none``, ``active`` or ``lapsed`` at ``now`` [s; own clock] (for telemetry)."""
        if self._heard is None:
            return "none"
        return "active" if self.lease_active(now) else "lapsed"

    def accept_operator(self, msg: OperatorInput, now: float) -> OperatorOutcome:
        """Take ``msg`` at ``now`` [s; own clock] if it is new and fits this robot; the command in
        force heard again renews its lease while it is live. Once the lease has lapsed the lapse is
        latched: the same command heard again (a restarted keeper republishing it) is
        :attr:`OperatorOutcome.LATCHED` and moves nothing; only a newer ``seq`` is taken."""
        if msg.robot != self.robot:
            return OperatorOutcome.MISMATCH
        now = float(now)
        heard = self._heard
        if msg.seq == self.operator_seq and heard is not None:
            if self.lease_active(now):
                self._heard = max(heard, now)
                return OperatorOutcome.RENEWED
            self._lapse(now)
            return OperatorOutcome.LATCHED
        if not seq_newer(msg.seq, self.operator_seq):
            return OperatorOutcome.STALE
        ids = list(msg.neighbors)
        if len(ids) != len(self.neighbors) or set(ids) != self._neighbor_set:
            return OperatorOutcome.MISMATCH
        arrays = (msg.translation, msg.rotation, msg.scaling)
        if any(a.shape != (len(ids),) for a in arrays):
            return OperatorOutcome.MISMATCH
        basis = np.asarray(arrays, dtype=float)
        scalars = (msg.scale, msg.scale_target, msg.scale_rate)
        finite = np.isfinite(basis).all() and all(math.isfinite(x) for x in scalars)
        if not finite or msg.scale <= 0 or msg.scale_target <= 0:
            return OperatorOutcome.MISMATCH
        order = [ids.index(j) for j in self.neighbors]
        lim = self.limits
        # the first command sets the scale; after it, the ramp starts where this robot's scale is
        s_now = None if self._t0 is None else self.scale_at(now)[0]
        s0, target, rate = lim.ramp_from(s_now, float(msg.scale), float(msg.scale_target), float(msg.scale_rate))
        basis = basis[:, order]
        worst = max(
            np.linalg.norm(combined_sigma(basis[0], basis[1], basis[2], s, r))
            for s in (lim.min_scale, lim.max_scale)
            for r in (-rate, rate)
        )
        cut = (
            abs(s0 - msg.scale) > 1e-3  # a jump from where this robot's scale is
            or target != msg.scale_target
            or rate != abs(msg.scale_rate)  # too fast, or "at once"
        )
        if cut or worst > self.max_sigma:
            self.clamped += 1
        self.sigma_basis = basis
        self.operator_seq = msg.seq
        self._s0 = s0
        self._target = target
        self._rate = rate
        self._t0 = now
        self._heard = now
        self._lapsed_at = None
        return OperatorOutcome.ACCEPTED

    def _lapse(self, now: float) -> bool:
        """Whether the lease has lapsed at ``now``; on the first call after the lapse, freeze the
        scale where the ramp had taken it when the lease ran out."""
        if self._heard is None or self.lease_active(now):
            return False
        if self._lapsed_at is None:
            self._lapsed_at = self._heard + self.lease_s
            t0 = self._lapsed_at if self._t0 is None else self._t0
            self._lapsed_scale = scale_ramp(self._s0, self._target, self._rate, self._lapsed_at - t0)[0]
        return True

    def scale_at(self, now: float) -> tuple[float, float]:
        """``(s, s')`` at ``now`` [s; own clock]: the scale and its rate [1/s] (frozen, with
        ``s' = 0``, once the lease has lapsed)."""
        if self._t0 is None:
            return self._s0, 0.0
        if self._lapse(now):
            return self._lapsed_scale, 0.0
        return scale_ramp(self._s0, self._target, self._rate, now - self._t0)

    def sigma_at(self, scale: float, scale_rate: float) -> np.ndarray:
        """Motion parameters (k,) [m/s] for the scale ``scale`` and scale rate ``scale_rate`` [1/s],
        cut down to ``|sigma| <= max_sigma_m_s``."""
        b = self.sigma_basis
        sigma = combined_sigma(b[0], b[1], b[2], scale, scale_rate)
        norm = float(np.linalg.norm(sigma))
        if norm > self.max_sigma:
            sigma = sigma * (self.max_sigma / norm)
        return sigma

    def _slew(self, goal: np.ndarray, dt: float) -> np.ndarray:
        """Move the sigma in use toward ``goal`` (k,) [m/s] by at most ``max_accel_m_s2 * dt``
        (its norm) and return it: a jump of the command becomes a ramp."""
        delta = goal - self._sigma
        reach = self.limits.max_accel_m_s2 * max(float(dt), 0.0)
        norm = float(np.linalg.norm(delta))
        if norm > reach:
            delta = delta * (reach / norm)
        self._sigma = self._sigma + delta
        return self._sigma.copy()

    def _shape_first(self, obs: Observation, scale: float) -> float:
        """How much of the operator's motion this robot follows (0-1): all of it while it tracks
        every neighbour and every edge is within ``limits.shape_first_error_m`` of its length (as
        measured, bias estimates left out: they are millimetres, and an estimator must not hide a
        distortion), none from twice that or with a neighbour lost: the shape comes first."""
        e0 = self.limits.shape_first_error_m
        if not (obs.tracked & (obs.rho > 0)).all():
            return 0.0
        worst = float(np.max(np.abs(obs.rho - scale * self.d), initial=0.0))
        return min(max(2.0 - worst / e0, 0.0), 1.0)

    # ------------------------------------------------------------------ control

    def step(self, obs: Observation, now: float, dt: float) -> ControlOutput:
        """Advance the estimators by ``dt`` [s; own clock] and compute the command at ``now``.

        Estimators advance only for edges this robot estimates whose neighbour is measured in the
        scan in use; neighbours that are not tracked contribute nothing to the command.
        """
        s, s_dot = self.scale_at(now)
        goal = self.sigma_at(s, s_dot) if self.lease_active(now) else np.zeros(len(self.neighbors))
        rho = obs.rho
        follow = self._shape_first(obs, s)
        sigma = self._slew(goal, dt) * follow  # the command ramps; the guard cuts at once
        if self._t0 is not None and self._rate > 0.0 and dt > 0:  # the scale ramp waits for the shape too
            self._t0 += dt * (1.0 - max(follow, SCALE_FOLLOW_MIN))
        if dt > 0:
            est = self.estimates & obs.measured
            if self.estimator_waits:  # an edge this far off is distorted, not biased: its estimator waits
                far = est & (np.abs(rho - s * self.d) >= self.limits.shape_first_error_m)
                est &= ~far
                if far.any():  # and lets go of what it learnt, toward no bias: an estimate must not hold a distortion
                    self.muhat[far] *= math.exp(-self.c * dt)
            if est.any():
                self.muhat[est] = estimator_step(self.muhat[est], rho[est], self.d[est], s, self.c, dt)
        active = obs.tracked & (rho > 0)
        if active.all():  # the usual case: every neighbour, no copies to take
            zhat = -obs.position / rho[:, None]
            feedforward = float(np.linalg.norm(sigma @ zhat))
            if feedforward > self.max_motion:
                sigma = sigma * (self.max_motion / feedforward)
            u = robot_velocity(zhat, rho, self.d, s, self.muhat, self.estimates, sigma, self.kappa)
        elif active.any():
            zhat = -obs.position[active] / rho[active, None]
            feedforward = float(np.linalg.norm(sigma[active] @ zhat))
            if feedforward > self.max_motion:
                sigma = sigma * (self.max_motion / feedforward)
            u = robot_velocity(
                zhat,
                rho[active],
                self.d[active],
                s,
                self.muhat[active],
                self.estimates[active],
                sigma[active],
                self.kappa,
            )
        else:
            u = np.zeros(2)
        errors = edge_errors(rho, self.d, s, self.muhat, self.estimates)
        return ControlOutput(u, errors, sigma, s, s_dot)


def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)
