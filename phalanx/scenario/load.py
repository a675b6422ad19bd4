"""``load_scenario``: the one call from a scenario file, or a packaged example's name, to a
resolved :class:`~phalanx.scenario.schema.Scenario`.

A *resolved scenario file* (``*.resolved.json``, :func:`write_resolved`) holds a scenario after
resolution (seeded defaults drawn, shape built, checks passed): ``phalanx up`` resolves the
scenario once and hands its world and keeper this file, so no process of a run resolves it
again. ``load_scenario`` reads it as it is (no overrides: they were applied before).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import msgspec

from phalanx.errors import ScenarioError
from phalanx.scenario.examples import find_scenario
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import Scenario, scenario_from_json, scenario_to_json

RESOLVED_SUFFIX = ".resolved.json"
"""How a resolved scenario file's name ends."""


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario: a file, or a packaged example by name
    (see :func:`find_scenario`; ``None`` is the default example)."""
    p = find_scenario(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("(file)", f"cannot read it: {exc.strerror}; check the path", str(p)) from None
    if p.name.endswith(RESOLVED_SUFFIX):
        return _resolved(text, str(p), overrides)
    if not any(line.split("#", 1)[0].strip() for line in text.splitlines()) and not overrides:
        raise ScenarioError(
            "(file)",
            "is empty: it would run the default square without saying so; write the fields to change "
            "(phalanx validate --fields lists them), or name a packaged example (phalanx examples)",
            str(p),
        )
    return resolve(parse_scenario_file(text, str(p), overrides), source=str(p))


def _resolved(text: str, source: str, overrides: Sequence[str]) -> Scenario:
    if overrides:
        raise ScenarioError(
            "--set", f"{overrides[0]!r}: a resolved scenario takes no overrides; set them on its TOML file", source
        )
    try:
        return scenario_from_json(text)
    except msgspec.DecodeError as exc:
        raise ScenarioError(
            "(file)",
            f"is not a resolved scenario ({exc}); write it again with `phalanx up` or give the TOML file",
            source,
        ) from None


def write_resolved(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` (resolved) to ``path`` (its name ends in :data:`RESOLVED_SUFFIX`)."""
    p = Path(path)
    if not p.name.endswith(RESOLVED_SUFFIX):
        raise ValueError(f"a resolved scenario file's name ends in {RESOLVED_SUFFIX}: {p}")
    p.write_text(scenario_to_json(scenario) + "\n")
    return p
