"""Wire messages for tests, built in one place: every field has a plausible default, any can be given.

Per-neighbour arrays may be given as numbers (lists, numpy); they are packed as float32 the way
an agent packs them. A test names only the fields it is about.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from phalanx.wire.messages import Telemetry, pack_f32


def _per_neighbour(value: Any, k: int, default: float) -> bytes:
    if isinstance(value, bytes):
        return value  # already packed (a malformed length on purpose, say)
    return pack_f32(np.full(k, default) if value is None else np.asarray(value, dtype=float))


def telemetry(
    robot: int = 1,
    neighbors: Sequence[int] | None = None,
    *,
    seq: int = 1,
    period: float = 0.2,
    ranges: Any = None,
    bearings: Any = None,
    errors: Any = None,
    muhat: Any = None,
    tracked: Sequence[bool] | None = None,
    estimates: Sequence[bool] | None = None,
    **fields: Any,
) -> Telemetry:
    """Robot ``robot``'s telemetry of tick ``seq`` (``tick`` and ``scan_seq`` follow ``seq``,
    ``stamp`` is ``seq * period`` [s; own clock]); one neighbour, robot ``robot + 1``, unless
    ``neighbors`` are given; every neighbour tracked, none estimated, all arrays 0 (ranges 1 m)
    unless given. Other :class:`Telemetry` fields pass through ``fields``."""
    neighbors = [robot + 1] if neighbors is None else list(neighbors)
    k = len(neighbors)
    values: dict[str, Any] = dict(
        robot=robot,
        seq=seq,
        tick=seq,
        stamp=seq * period,
        tick_period=period,
        compute_time=0.001,
        scan_seq=seq,
        scan_age=0.01,
        neighbors=neighbors,
        ranges=_per_neighbour(ranges, k, 1.0),
        bearings=_per_neighbour(bearings, k, 0.0),
        errors=_per_neighbour(errors, k, 0.0),
        muhat=_per_neighbour(muhat, k, 0.0),
        estimates=list(estimates) if estimates is not None else [False] * k,
        tracked=list(tracked) if tracked is not None else [True] * k,
        scale=1.0,
        vx=0.0,
        vy=0.0,
    )
    values.update(fields)
    return Telemetry(**values)
