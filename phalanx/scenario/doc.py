"""The scenario field reference, generated from the schema in :mod:`phalanx.scenario.schema`.

Every table of docs/SCENARIOS.md between ``<!-- fields: SECTION -->`` and ``<!-- end fields -->``
is rendered here from ``msgspec.inspect``: field, type, default, allowed range, unit and the
``description`` declared on the field. The prose around the markers is written by hand.

    phalanx validate --fields                        # print every section's table
    phalanx validate --fields --check-doc FILE       # exit 1 if FILE's tables differ from the schema
    phalanx validate --fields --write-doc FILE       # rewrite FILE's tables from the schema
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import msgspec
import msgspec.inspect as mi

from phalanx.scenario.schema import ScenarioFile
from phalanx.scenario.validate import bounds_text, declared_choices, toml_literal, type_text

_UNITS = [
    ("_m_s", "m/s"),
    ("_deg_s", "deg/s"),
    ("_hz", "Hz"),
    ("_deg", "deg"),
    ("_rad", "rad"),
    ("_m", "m"),
    ("_s", "s"),
]
_BLOCK = re.compile(r"(<!-- fields: (?P<name>[\w.\[\]=\" ]+?) -->\n)(?P<body>.*?)(<!-- end fields -->)", re.S)


@dataclass(frozen=True)
class Section:
    """One table of the reference: ``name`` as the docs' markers name it (``obstacles.circle``),
    ``path`` the dotted field it is found at (``obstacles``), and its Struct's schema."""

    name: str
    path: str
    struct: mi.StructType


def sections(root: mi.StructType | None = None) -> list[Section]:
    """Every table of a scenario file, in file order: the top level, ``[formation]``,
    ``[[robots]]``, ``world.lidar``, and one per tagged kind (``obstacles.circle``)."""
    root = root if root is not None else cast(mi.StructType, mi.type_info(ScenarioFile))
    out = [Section("top level", "", root)]

    def visit(prefix: str, st: mi.StructType) -> None:
        for f in st.fields:
            name = f"{prefix}{f.encode_name}"
            for kind, sub in _nested(f.type):
                label = f"{name}.{kind}" if kind else name
                out.append(Section(label, name, sub))
                visit(f"{name}.", sub)

    visit("", root)
    return out


def _nested(t: Any) -> list[tuple[str, mi.StructType]]:
    """The Structs a field holds: itself, its list items, or the kinds of a tagged union."""
    t = _bare(t)
    if isinstance(t, mi.ListType):
        t = _bare(t.item_type)
    if isinstance(t, mi.StructType):
        return [(str(t.tag) if t.tag is not None else "", t)]
    if isinstance(t, mi.UnionType):
        return [(str(m.tag) if m.tag is not None else "", m) for m in t.types if isinstance(m, mi.StructType)]
    return []


def _bare(t: Any) -> Any:
    return t.type if isinstance(t, mi.Metadata) else t


def _meta(t: Any) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """(the type under its metadata, its json-schema extras, its ``extra``), looking inside ``X | None``."""
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        if len(members) == 1 and isinstance(members[0], mi.Metadata):
            m = members[0]
            return m.type, m.extra_json_schema or {}, m.extra or {}
    if isinstance(t, mi.Metadata):
        return t.type, t.extra_json_schema or {}, t.extra or {}
    return t, {}, {}


def _range(t: Any) -> str:
    t = _bare(t)
    if isinstance(t, mi.UnionType):
        parts = [_range(m) for m in t.types if not isinstance(m, mi.NoneType)]
        return "; ".join(p for p in parts if p)
    if isinstance(t, (mi.IntType, mi.FloatType)):
        return _cell(bounds_text(t))
    if isinstance(t, mi.StrType) and t.pattern:
        return f"matches `{t.pattern}`"
    if isinstance(t, (mi.ListType, mi.TupleType)):
        items = t.item_types if isinstance(t, mi.TupleType) else (t.item_type,)
        inner = {_range(i) for i in items} - {""}
        return f"each {inner.pop()}" if len(inner) == 1 else ""
    return ""


def _unit(name: str, extra: dict[str, Any]) -> str:
    if "unit" in extra:
        return str(extra["unit"])
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _default(f: mi.Field) -> str:
    if f.required:
        return "required"
    if f.default_factory is not msgspec.NODEFAULT:
        value = f.default_factory()
        return "" if value in ([], {}) else f"`{toml_literal(value)}`"
    if f.default is None:
        return ""
    if isinstance(f.default, msgspec.Struct):
        return ""
    return f"`{toml_literal(f.default)}`"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _type_cell(t: Any, cls: type, name: str) -> str:
    inner, _, _ = _meta(t)
    if isinstance(inner, mi.LiteralType):
        return ", ".join(toml_literal(v) for v in declared_choices(cls, name) or inner.values)
    nested = _nested(t)
    if nested:
        kinds = [k for k, _ in nested if k]
        if isinstance(_bare(inner), mi.ListType):
            return "array of tables" + (f" ({', '.join(kinds)})" if kinds else "")
        return "table"
    return _cell(type_text(inner).replace(" | ", " or ").replace(" or null", ""))


def render_section(section: Section) -> str:
    """The Markdown table of one section."""
    st = section.struct
    lines = ["| field | type | default | range | unit | meaning |", "|---|---|---|---|---|---|"]
    if st.tag_field is not None:
        lines.append(f"| `{st.tag_field}` | {toml_literal(st.tag)} | required |  |  | selects this kind |")
    prefix = f"{section.path}." if section.path else ""
    for f in st.fields:
        inner, schema, extra = _meta(f.type)
        description = schema.get("description", "")
        if _nested(f.type):
            description = description or f"see `{prefix}{f.encode_name}` below"
        cells = [
            f"`{f.encode_name}`",
            _type_cell(f.type, st.cls, f.name),
            _default(f),
            _range(inner),
            _unit(f.encode_name, extra),
            _cell(description),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render_all() -> str:
    """Every section's table, each under its marker (what ``phalanx validate --fields`` prints)."""
    return "\n".join(f"<!-- fields: {s.name} -->\n{render_section(s)}<!-- end fields -->\n" for s in sections())


def update_doc(text: str) -> str:
    """``text`` with every generated block re-rendered from the schema; raises ``KeyError`` for a
    marker naming no section."""
    table = {s.name: s for s in sections()}

    def fill(m: re.Match[str]) -> str:
        return str(m.group(1)) + render_section(table[m.group("name")]) + str(m.group(4))

    return _BLOCK.sub(fill, text)


def missing_sections(text: str) -> list[str]:
    """Sections of the schema that ``text`` has no generated block for."""
    present = {m.group("name") for m in _BLOCK.finditer(text)}
    return [s.name for s in sections() if s.name not in present]


def check_or_write(path: Path, write: bool) -> str | None:
    """Re-render ``path``'s field tables: write them back (``write``) or compare. Returns the
    problem in one line, or ``None`` when the file is (now) current."""
    text = path.read_text()
    try:
        new = update_doc(text)
    except KeyError as exc:
        return f"{path}: marker names no section: {exc}; sections are: {', '.join(s.name for s in sections())}"
    missing = missing_sections(new)
    if missing:
        return f"{path}: no field table for: {', '.join(missing)}; add <!-- fields: NAME --> and <!-- end fields --> markers"
    if write:
        if new != text:
            path.write_text(new)
        return None
    if new != text:
        return f"{path}: field tables differ from the schema; run phalanx validate --fields --write-doc {path}"
    return None
