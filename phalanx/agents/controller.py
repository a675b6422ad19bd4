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
:meth:`Controller.sigma_at`): whatever arrives is clamped to the robot's ``config.limits``
(scale into ``[min_scale, max_scale]``, ``|s'| <= max_scale_rate``, ``|sigma| <=
config.max_sigma_m_s``, and the operator's part of the command ``|sum_j zhat_j sigma_j| <=
config.max_motion_m_s``), so no finite value, however absurd, reaches the control law beyond
what the limits permit. A command is held for ``config.operator_lease_s`` [s; own clock]
after it was last heard (the keeper republishes it, renewing the lease); when the lease lapses
sigma drops to zero and the scale stays where it is: the shape holds still. Hearing the same
command again after a lapse takes it up again, as if new.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from phalanx.agents.inputs import OperatorInput
from phalanx.agents.tracker import Observation
from phalanx.core.control import edge_errors, estimator_step, robot_velocity
from phalanx.core.motion import combined_sigma, scale_ramp
from phalanx.scenario.agent_config import AgentConfig
from phalanx.wire.messages import seq_newer


class OperatorOutcome(enum.Enum):
    """What :meth:`Controller.accept_operator` did with a command."""

    ACCEPTED = "accepted"
    RENEWED = "renewed"  # the command in force heard again: its lease is renewed
    STALE = "stale"  # an older seq than the one in force: a reordered or superseded command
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
        self.limits = config.limits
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
        force heard again renews its lease (and takes it up again if the lease had lapsed)."""
        if msg.robot != self.robot:
            return OperatorOutcome.MISMATCH
        now = float(now)
        heard = self._heard
        renew = msg.seq == self.operator_seq and heard is not None
        if renew and heard is not None and self.lease_active(now):
            self._heard = max(heard, now)
            return OperatorOutcome.RENEWED
        if not renew and not seq_newer(msg.seq, self.operator_seq):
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
        s0 = _clip(float(msg.scale), lim.min_scale, lim.max_scale)
        target = _clip(float(msg.scale_target), lim.min_scale, lim.max_scale)
        rate = min(abs(float(msg.scale_rate)), lim.max_scale_rate)
        basis = basis[:, order]
        worst = max(
            np.linalg.norm(combined_sigma(basis[0], basis[1], basis[2], s, r))
            for s in (lim.min_scale, lim.max_scale)
            for r in (-rate, rate)
        )
        if (s0, target, rate) != (msg.scale, msg.scale_target, abs(msg.scale_rate)) or worst > self.max_sigma:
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

    # ------------------------------------------------------------------ control

    def step(self, obs: Observation, now: float, dt: float) -> ControlOutput:
        """Advance the estimators by ``dt`` [s; own clock] and compute the command at ``now``.

        Estimators advance only for edges this robot estimates whose neighbour is measured in the
        scan in use; neighbours that are not tracked contribute nothing to the command.
        """
        s, s_dot = self.scale_at(now)
        sigma = self.sigma_at(s, s_dot) if self.lease_active(now) else np.zeros(len(self.neighbors))
        rho = obs.rho
        if dt > 0:
            est = self.estimates & obs.measured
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
