"""``phalanx play RUN.mcap``: a recording put back onto a live router as the replay identity.

The ``replay`` user (:data:`phalanx.roles.REPLAY`, ``<run dir>/credentials/replay.json``) may
put what the world, the agents and the operator wrote (scans, velocity and operator commands,
truth, ``world/meta``, ``world/shape``) and subscribe nothing. :func:`play` reads the recording
(:func:`phalanx.sim.replay.load_samples`) and hosts a :class:`~phalanx.sim.replay.RecordingPlayer`
on the wall clock: world time 0 of the recording plays when it starts, every sample at its
recorded world time divided by ``rate``.

With ``robot`` K it plays robot K's inputs only (``scan/K``, ``op/K``, and the fleet's
``world/meta`` and ``world/shape``), and starts once agent K's scan subscription is matched
(within ``wait_s``), so a live agent K runs against its recorded scans from its first ticks.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from phalanx import roles
from phalanx.clock import WallClock
from phalanx.errors import InputError, RunError
from phalanx.loop import run_loops
from phalanx.runtime.session import load_credentials, open_client
from phalanx.runtime.transport import ZenohTransport
from phalanx.sim.replay import RecordingPlayer, load_samples
from phalanx.wire import keys

log = logging.getLogger("phalanx.play")


@dataclass(frozen=True)
class PlayStats:
    """What a play did: samples published of those to play, and the recording's span [s; world time]."""

    published: int
    samples: int
    span_s: float


def _wait_for(matched: Callable[[], bool], stop: threading.Event, wait_s: float) -> bool:
    deadline = time.monotonic() + wait_s
    while not matched():
        if stop.is_set() or time.monotonic() >= deadline:
            return False
        stop.wait(0.01)
    return True


def play(
    path: Path,
    credentials: Path,
    stop: threading.Event,
    *,
    endpoint: str | None = None,
    robot: int | None = None,
    rate: float = 1.0,
    wait_s: float = 30.0,
    out: Callable[[str], None] = print,
    connect_timeout_ms: int = 5000,
) -> PlayStats:
    """Play recording ``path`` until its end or ``stop``; what was published."""
    creds = load_credentials(credentials)
    if creds.user != roles.REPLAY.user:
        raise InputError(
            f"--credentials {credentials} belongs to {creds.user!r}; give the replay's, <run dir>/credentials/replay.json"
        )
    played = load_samples(path, robot)
    if played.fleet != creds.fleet:
        raise InputError(
            f"recording {path} is of fleet {played.fleet!r} and --credentials of fleet {creds.fleet!r}; "
            "play it into a run directory made for its fleet"
        )
    start_at = min(0.0, played.samples[0].at_s)  # the recording's world time 0 plays at the start
    with open_client(credentials, endpoint, connect_timeout_ms) as session, ZenohTransport(session) as transport:
        if robot is not None:
            scan_key = keys.scan(played.fleet, robot)
            if not _wait_for(lambda: transport.matching(scan_key), stop, wait_s):
                if stop.is_set():
                    return PlayStats(0, len(played.samples), played.span_s)
                raise RunError(
                    f"no agent {robot} subscribed {scan_key} within {wait_s:g} s; start it first "
                    f"(`phalanx agent --config <run dir>/agents/agent-{robot}.json`) or give --wait more seconds"
                )
        clock = WallClock()
        player = RecordingPlayer(played.samples, transport, clock, rate=rate, start_s=clock.now(), origin_s=start_at)
        log.info(
            "play started fleet=%s robot=%s samples=%d span_s=%.3f rate=%g",
            played.fleet,
            "all" if robot is None else robot,
            len(played.samples),
            played.span_s,
            rate,
        )
        run_loops([player], clock.timebase, stop=stop)
        log.info("play finished published=%d samples=%d", player.published, len(played.samples))
        out(
            f"played {player.published} of {len(played.samples)} messages ({played.span_s:.1f} s recorded, at {rate:g}x)"
        )
        return PlayStats(player.published, len(played.samples), played.span_s)
