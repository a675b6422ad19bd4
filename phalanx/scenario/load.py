"""``load_scenario``: the one call from a scenario file, or a packaged example's name, to a
resolved :class:`~phalanx.scenario.schema.Scenario`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from phalanx.errors import ScenarioError
from phalanx.scenario.examples import find_scenario
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import Scenario


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario: a file, or a packaged example by name
    (see :func:`find_scenario`; ``None`` is the default example)."""
    p = find_scenario(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("(file)", f"cannot read it: {exc.strerror}; check the path", str(p)) from None
    return resolve(parse_scenario_file(text, str(p), overrides), source=str(p))
