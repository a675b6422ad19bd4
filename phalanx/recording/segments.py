"""A run's recording as segments: ``run.mcap``, ``run.001.mcap``, ``run.002.mcap``, ...

A recorder that is restarted (it crashed, or the launcher restarted it) never overwrites what
it wrote before: it writes the next free segment. Readers take the first segment's path and
read every segment after it as one recording (:func:`segments`).
"""

from __future__ import annotations

import re
from pathlib import Path

from phalanx.errors import InputError

MAX_SEGMENTS = 999
_SEGMENT = re.compile(r"^(?P<stem>.+)\.(?P<index>[0-9]{3})$")


def segment_path(first: str | Path, index: int) -> Path:
    """Segment ``index`` of the recording whose first segment is ``first`` (index 0 is ``first``)."""
    p = Path(first)
    if index == 0:
        return p
    if not 1 <= index <= MAX_SEGMENTS:
        raise InputError(f"segment index {index} must be between 0 and {MAX_SEGMENTS}")
    return p.with_name(f"{p.stem}.{index:03d}{p.suffix}")


def next_segment(first: str | Path) -> Path:
    """The first segment of ``first`` that does not exist yet (``first`` itself if it is new)."""
    for index in range(MAX_SEGMENTS + 1):
        p = segment_path(first, index)
        if not p.exists():
            return p
    raise InputError(f"{first} already has {MAX_SEGMENTS} segments; record into a new file or run dir")


def segments(path: str | Path) -> list[Path]:
    """The segments to read for ``path``, in order.

    For a first segment (``run.mcap``): itself and every ``run.NNN.mcap`` after it, in index
    order (a missing index ends nothing: later ones are still read). For a path that names a
    later segment (``run.002.mcap``): that file only.
    """
    p = Path(path)
    if _SEGMENT.match(p.stem):
        return [p]
    later = []
    for sibling in p.parent.glob(f"{p.stem}.[0-9][0-9][0-9]{p.suffix}"):
        m = _SEGMENT.match(sibling.stem)
        if m and m.group("stem") == p.stem and int(m.group("index")) >= 1:
            later.append((int(m.group("index")), sibling))
    return [p, *(s for _, s in sorted(later))]
