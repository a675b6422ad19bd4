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
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from phalanx.agents.perception import Observation
from phalanx.core.control import edge_errors, estimator_step, robot_velocity
from phalanx.core.motion import combined_sigma, scale_ramp
from phalanx.scenario import AgentConfig
from phalanx.agents.inputs import OperatorInput


class OperatorOutcome(enum.Enum):
    """What :meth:`Controller.accept_operator` did with a command."""

    ACCEPTED = "accepted"
    STALE = "stale"  # seq <= the last accepted seq: a republished or reordered command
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
                raise ValueError(f"robot {config.robot}: {name} has {len(getattr(config, name))} entries "
                                 f"for {k} neighbours; give one per neighbour")
        self.d = np.asarray(config.distances_m, dtype=float)
        self.estimates = np.asarray(config.estimates, dtype=bool)
        self.kappa = float(config.kappa)
        self.c = float(config.c)
        self.muhat = np.zeros(k)
        self.sigma_basis = np.zeros((3, k))  # translation, rotation, scaling [m/s]
        self.operator_seq = -1
        self._neighbor_set = set(self.neighbors)
        self._s0 = 1.0
        self._target = 1.0
        self._rate = 0.0
        self._t0: float | None = None

    # ------------------------------------------------------------------ operator

    def accept_operator(self, msg: OperatorInput, now: float) -> OperatorOutcome:
        """Take ``msg`` at ``now`` [s; own clock] if it is new and fits this robot."""
        if msg.robot != self.robot:
            return OperatorOutcome.MISMATCH
        if msg.seq <= self.operator_seq:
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
        self.sigma_basis = basis[:, order]
        self.operator_seq = msg.seq
        self._s0 = float(msg.scale)
        self._target = float(msg.scale_target)
        self._rate = abs(float(msg.scale_rate))
        self._t0 = float(now)
        return OperatorOutcome.ACCEPTED

    def scale_at(self, now: float) -> tuple[float, float]:
        """``(s, s')`` at ``now`` [s; own clock]: the scale and its rate [1/s]."""
        if self._t0 is None:
            return self._s0, 0.0
        return scale_ramp(self._s0, self._target, self._rate, now - self._t0)

    def sigma_at(self, scale: float, scale_rate: float) -> np.ndarray:
        """Motion parameters (k,) [m/s] for the scale ``scale`` and scale rate ``scale_rate`` [1/s]."""
        b = self.sigma_basis
        return combined_sigma(b[0], b[1], b[2], scale, scale_rate)

    # ------------------------------------------------------------------ control

    def step(self, obs: Observation, now: float, dt: float) -> ControlOutput:
        """Advance the estimators by ``dt`` [s; own clock] and compute the command at ``now``.

        Estimators advance only for edges this robot estimates whose neighbour is measured in the
        scan in use; neighbours that are not tracked contribute nothing to the command.
        """
        s, s_dot = self.scale_at(now)
        sigma = self.sigma_at(s, s_dot)
        rho = obs.rho
        if dt > 0:
            est = self.estimates & obs.measured
            if est.any():
                self.muhat[est] = estimator_step(self.muhat[est], rho[est], self.d[est], s, self.c, dt)
        active = obs.tracked & (rho > 0)
        if active.any():
            zhat = -obs.position[active] / rho[active, None]
            u = robot_velocity(zhat, rho[active], self.d[active], s, self.muhat[active], self.estimates[active],
                               sigma[active], self.kappa)
        else:
            u = np.zeros(2)
        errors = edge_errors(rho, self.d, s, self.muhat, self.estimates)
        return ControlOutput(u, errors, sigma, s, s_dot)
