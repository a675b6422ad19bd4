"""The pure law's inputs for an estimator assignment and per-robot range biases (shared by the experiments)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class BiasedEdges:
    """Per edge, for ``control.stacked_velocity`` and the estimators: ``offsets`` (m, 2) what the
    tail and head add to their reading [m], ``estimator`` (m,) the estimating robot (the head
    where ``est`` marks neither end), ``reading_offset`` (m,) the estimating end's offset and
    ``other_offset`` (m,) the other end's [m]."""

    offsets: np.ndarray
    estimator: np.ndarray
    reading_offset: np.ndarray
    other_offset: np.ndarray

    @property
    def mu_true(self) -> np.ndarray:
        """The discrepancy each estimator should find (m,) [m]."""
        return self.reading_offset - self.other_offset


def biased_edges(edges: np.ndarray, est: np.ndarray, bias: np.ndarray) -> BiasedEdges:
    """``edges`` (m, 2), ``est`` (m, 2) tail/head estimates flags, ``bias`` (n,) per robot [m]."""
    offsets = np.column_stack([bias[edges[:, 0]], bias[edges[:, 1]]])
    return BiasedEdges(
        offsets=offsets,
        estimator=np.where(est[:, 0], edges[:, 0], edges[:, 1]),
        reading_offset=np.where(est[:, 0], offsets[:, 0], offsets[:, 1]),
        other_offset=np.where(est[:, 0], offsets[:, 1], offsets[:, 0]),
    )


def drift_velocity(
    shape, bias: np.ndarray, kappa: float = 1.0, dt: float = 0.05, duration_s: float = 300.0
) -> np.ndarray:
    """Steady velocity (2,) [m/s; shape frame] of the pure law without estimators.

    Every robot controls every edge it has, reading its true distance plus its own ``bias``
    (n,) [m] (exact geometry, no noise, no friction); integrated from the desired shape for
    ``duration_s`` [s], after which every robot moves at the same velocity, returned here.
    """
    offsets = biased_edges(shape.edges, np.zeros((len(shape.edges), 2), dtype=bool), np.asarray(bias, dtype=float))
    return offsets_drift_velocity(shape, offsets.offsets, kappa, dt, duration_s)


def offsets_drift_velocity(
    shape, offsets: np.ndarray, kappa: float = 1.0, dt: float = 0.05, duration_s: float = 300.0
) -> np.ndarray:
    """:func:`drift_velocity` for what each end of each edge adds to its reading, ``offsets`` (m, 2)
    [m] (tail, head): a robot's bias is the same on all its edges, a mean error of its perception
    (e.g. spikes) need not be."""
    from phalanx.core import control

    e = shape.edges
    p = shape.positions.copy()
    for _ in range(int(duration_s / dt)):
        p = p + dt * control.stacked_velocity(e, p, shape.distances, kappa=kappa, range_offsets=offsets)
    return control.stacked_velocity(e, p, shape.distances, kappa=kappa, range_offsets=offsets).mean(axis=0)
