"""TOML text and ``--set dotted.key=value`` overrides to a :class:`~phalanx.scenario.schema.ScenarioFile`."""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from typing import Any

from phalanx.errors import ScenarioError
from phalanx.scenario.schema import ScenarioFile
from phalanx.scenario.validate import decode_scenario_data


def parse_scenario_file(text: str, source: str = "<scenario>", overrides: Sequence[str] = ()) -> ScenarioFile:
    """Decode TOML text (plus overrides) into a :class:`ScenarioFile`, or raise ``ScenarioError``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("(file)", f"not valid TOML: {exc}", source) from None
    for item in overrides:
        _apply_override(data, item, source)
    return decode_scenario_data(data, source)


def _apply_override(data: dict[str, Any], assignment: str, source: str) -> None:
    if "=" not in assignment:
        raise ScenarioError("--set", f"{assignment!r} is not key=value; write e.g. --set gains.c=1.0", source)
    key, raw = assignment.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts[:-1]):
        if part == "robots" and depth == 0:
            continue
        if depth == 1 and parts[0] == "robots":
            try:
                rid = int(part)
            except ValueError:
                raise ScenarioError(
                    key, f"robot {part!r} is not a robot id; write e.g. robots.2.range_bias_m=0.004", source
                ) from None
            robots = data.setdefault("robots", [])
            match = [r for r in robots if isinstance(r, dict) and r.get("id") == rid]
            if match:
                node = match[0]
            else:
                node = {"id": rid}
                robots.append(node)
            continue
        nxt = node.get(part) if isinstance(node, dict) else None
        if nxt is None:
            nxt = {}
            node[part] = nxt
        if not isinstance(nxt, dict):
            raise ScenarioError(key, f"{part!r} is a value, not a section; cannot set {key}", source)
        node = nxt
    node[parts[-1]] = value
