"""A small YAML emitter for what Phalanx writes as YAML: the Compose file.

Block style, two spaces of indentation, ``#`` comments above any mapping entry, and scalars
written so that every YAML reader (YAML 1.1's PyYAML inside docker-compose 1.29 as well as YAML
1.2's) reads them back as the same value: a string is plain only when it cannot be taken for
anything else (no number, boolean, null, ``1000:1000`` sexagesimal, indicator or ``: ``),
otherwise double-quoted with JSON's escapes, which YAML's double-quoted style shares. Mappings,
lists, strings, integers, floats, booleans and null; nothing else is needed.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

PLAIN = re.compile(r"(?:[A-Za-z_/]|\.(?![0-9]))[A-Za-z0-9_./-]*(?::[A-Za-z0-9_./-]+)*")
"""A string written without quotes: starts with a letter, ``_``, ``/`` or a ``.`` not before a
digit (``.5`` is a number); letters, digits, ``_./-`` and single colons inside
(``phalanx:latest``, ``/run/phalanx:ro``)."""

SPECIAL_WORDS = {"y", "n", "yes", "no", "on", "off", "true", "false", "null", "nan", "inf", ".nan", ".inf", "~"}
"""Words a YAML 1.1 or 1.2 reader takes for a boolean, null or number (any letter case)."""

Comments = Mapping[tuple[str, ...], str]
"""A comment (one or more lines) to write above the entry at a path of mapping keys."""


def _escaped(ch: str) -> str:
    """``ch`` as it may stand in a double-quoted YAML scalar: JSON escaped the control characters;
    what YAML does not print (DEL, C1, non-characters) or reads as a line break (NEL, U+2028/9)
    is escaped too."""
    code = ord(ch)
    printable = code in (0x09, 0x0A, 0x0D) or 0x20 <= code <= 0x7E or 0xA0 <= code <= 0xD7FF
    printable = printable or 0xE000 <= code <= 0xFFFD or code >= 0x10000
    if printable and code not in (0x2028, 0x2029):
        return ch
    return f"\\u{code:04x}" if code <= 0xFFFF else f"\\U{code:08x}"


def scalar(value: Any) -> str:
    """One scalar as YAML text."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r}: a Compose file has no place for a non-finite number")
        text = repr(value)
        mantissa, e, exponent = text.partition("e")
        # YAML 1.1 reads a float only with a point in it (5e-324 would be a string)
        return text if "." in mantissa else f"{mantissa}.0{e}{exponent}"
    if isinstance(value, str):
        if PLAIN.fullmatch(value) and value.lower() not in SPECIAL_WORDS:
            return value
        return "".join(_escaped(ch) for ch in json.dumps(value, ensure_ascii=False))
    raise TypeError(f"{type(value).__name__} is not a YAML scalar this emitter writes")


def _comment(lines: list[str], text: str, indent: str) -> None:
    for line in text.splitlines():
        lines.append(f"{indent}# {line}".rstrip())


def _emit(value: Any, indent: int, path: tuple[str, ...], comments: Comments, lines: list[str]) -> None:
    pad = " " * indent
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"mapping key {key!r} at {'/'.join(path) or 'the top'} is not a string")
            here = (*path, key)
            if here in comments:
                _comment(lines, comments[here], pad)
            _entry(f"{pad}{scalar(key)}:", item, indent, here, comments, lines)
        return
    for item in value:  # a sequence (the caller checked)
        _entry(f"{pad}-", item, indent, path, comments, lines)


def _entry(head: str, item: Any, indent: int, path: tuple[str, ...], comments: Comments, lines: list[str]) -> None:
    if isinstance(item, Mapping) or (isinstance(item, Sequence) and not isinstance(item, str)):
        if not item:
            lines.append(f"{head} {'{}' if isinstance(item, Mapping) else '[]'}")
            return
        lines.append(head)
        _emit(item, indent + 2, path, comments, lines)
        return
    lines.append(f"{head} {scalar(item)}")


def dump(document: Mapping[str, Any], comments: Comments | None = None, header: Sequence[str] = ()) -> str:
    """``document`` as YAML text, ``header`` lines as ``#`` comments on top, ``comments`` above
    the entries they name."""
    lines: list[str] = []
    for line in header:
        lines.append(f"# {line}".rstrip())
    _emit(document, 0, (), comments or {}, lines)
    return "\n".join(lines) + "\n"
