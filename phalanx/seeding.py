"""One seeding scheme for every role and both run modes: a seed and a stream give a generator.

Every random stream of a run is drawn from a :class:`numpy.random.SeedSequence` named by a seed
and a spawn key, so a stream never depends on which process, host or loop order draws it:

- the world's noise (LIDAR noise and spikes, everything :class:`phalanx.world.model.World`
  draws): the scenario's ``seed``, key ``(WORLD_NOISE,)``; a world resumed from a snapshot
  taken at world time ``t`` draws from ``(WORLD_NOISE, round(t * 1000))`` (its noise is not
  replayed, and two resumes at different times differ);
- robot K's tick jitter (:class:`phalanx.agents.clock.TickSchedule`): its own seed
  (``AgentConfig.seed``, the scenario's seed * 1000 + K), key ``(AGENT_TICKS,)``;
- robot K's friction-pulse dither (:class:`phalanx.agents.actuation.FrictionCompensator`): its
  own seed, key ``(AGENT_DITHER,)``.

``phalanx sim`` and ``phalanx up`` build every role through :mod:`phalanx.build`, which takes its
generators from here, so a seed gives every role the same streams in both modes. A robot's own
seed is all it knows: it cannot derive the world's stream (and the biases) from it.
"""

from __future__ import annotations

import numpy as np

WORLD_NOISE = 0
AGENT_TICKS = 1
AGENT_DITHER = 2


def stream(seed: int, *key: int) -> np.random.Generator:
    """The generator of stream ``key`` under ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)))


def world_noise(seed: int, resumed_at_s: float | None = None) -> np.random.Generator:
    """The world's noise stream (``resumed_at_s`` [s; world time]: a world resumed from a snapshot)."""
    if resumed_at_s is None:
        return stream(seed, WORLD_NOISE)
    return stream(seed, WORLD_NOISE, round(float(resumed_at_s) * 1000))


def agent_ticks(agent_seed: int) -> np.random.Generator:
    """Robot K's tick-jitter stream, from its own seed (``AgentConfig.seed``)."""
    return stream(agent_seed, AGENT_TICKS)


def agent_dither(agent_seed: int) -> np.random.Generator:
    """Robot K's friction-pulse dither stream, from its own seed."""
    return stream(agent_seed, AGENT_DITHER)
