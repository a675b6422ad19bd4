"""Plain data (a TOML document's tables) checked against the schema, and where and why it breaks.

msgspec decodes; when it refuses, :func:`locate` walks the schema (``msgspec.inspect``) over the
same data to find the first bad field and say what it must be, so no error message depends on
msgspec's wording. The words for types and ranges (:func:`type_text`, :func:`bounds_text`) are
the field reference's too (:mod:`phalanx.scenario.doc`).
"""

from __future__ import annotations

import math
import re
import typing
from functools import cache
from typing import Any, Literal

import msgspec
import msgspec.inspect as mi

from phalanx.errors import ScenarioError
from phalanx.scenario.schema import ScenarioFile

_T = typing.TypeVar("_T")

# A path into a scenario is a tuple of field names (str) and list indices (int); a [[robots]]
# entry is named by its id, ``robots.2.range_bias_m`` (the address ``--set`` takes), unless its id
# is itself the problem: ``robots[0].id``.


def _dotted(path: tuple[Any, ...]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _item_path(path: tuple[Any, ...], k: int, item: Any) -> tuple[Any, ...]:
    if path == ("robots",) and isinstance(item, dict):
        rid = item.get("id")
        if isinstance(rid, int) and not isinstance(rid, bool) and rid >= 1:
            return ("robots", str(rid))
    return (*path, k)


def _check_finite(obj: Any, path: tuple[Any, ...], source: str) -> None:
    """NaN and infinity are refused everywhere (TOML allows them; no field means them)."""
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ScenarioError(_dotted(path), f"{obj!r} is not a finite number; give a real value", source)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, (*path, str(k)), source)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, _item_path(path, i, v), source)


def decode_scenario_data(data: dict[str, Any], source: str = "<scenario>") -> ScenarioFile:
    """Check plain data (a TOML document's tables) against the schema and decode it.

    msgspec decodes; when it refuses, :func:`_locate` walks the schema (``msgspec.inspect``) over
    the same data to find the first bad field and say what it must be, so no error message
    depends on msgspec's wording.
    """
    return decode_checked(data, ScenarioFile, source)


def decode_checked(data: dict[str, Any], struct: type[_T], source: str) -> _T:
    """Decode plain data (a TOML document's tables) into ``struct`` with the scenario's checks:
    NaN refused, and the first bad field named with its fix (:class:`ScenarioError`). Sweep
    files use it too."""
    _check_finite(data, (), source)
    try:
        return msgspec.convert(data, struct)
    except msgspec.ValidationError as exc:
        _locate(data, _schema() if struct is ScenarioFile else mi.type_info(struct), (), None, source)
        raise ScenarioError(
            "(file)", f"does not fit the schema (msgspec: {exc}); see the field reference in the docs", source
        ) from None


@cache
def _schema() -> mi.StructType:
    return typing.cast(mi.StructType, mi.type_info(ScenarioFile))  # a Struct type inspects as StructType


# ---- the schema walk (runs only on data msgspec refused)

_KIND: list[tuple[type | tuple[type, ...], str]] = [
    (bool, "a boolean"),
    (int, "an integer"),
    (float, "a number"),
    (str, "a string"),
    ((list, tuple), "an array"),
    (dict, "a table"),
]


def _kind(value: Any) -> str:
    for cls, name in _KIND:
        if isinstance(value, cls):
            return name
    return f"a {type(value).__name__}"


def toml_literal(value: Any) -> str:
    """``value`` as it is written in a scenario file (messages and the generated field reference)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return repr(value)


def _num(x: float) -> str:
    return f"{x:g}"


def bounds_text(t: Any) -> str:
    """A numeric type's range in words: ``greater than 0``, ``between 0 and 1``, ``at least 8``."""
    if t.ge is not None and t.le is not None:
        return f"between {_num(t.ge)} and {_num(t.le)}"
    words = [(t.ge, "at least"), (t.gt, "greater than"), (t.le, "at most"), (t.lt, "less than")]
    return " and ".join(f"{word} {_num(v)}" for v, word in words if v is not None)


def type_text(t: Any) -> str:  # noqa: C901 - a dispatch on the schema's type kinds
    """A schema type in words, as the scenario docs and errors name it."""
    t = t.type if isinstance(t, mi.Metadata) else t
    if isinstance(t, mi.FloatType):
        return "number"
    if isinstance(t, mi.IntType):
        return "integer"
    if isinstance(t, mi.StrType):
        return "string"
    if isinstance(t, mi.BoolType):
        return "boolean"
    if isinstance(t, mi.LiteralType):
        return " | ".join(toml_literal(v) for v in t.values)
    if isinstance(t, mi.TupleType):
        if len(t.item_types) == 2 and all(isinstance(_bare(i), mi.FloatType) for i in t.item_types):
            return "[x, y]"
        return "[" + ", ".join(type_text(i) for i in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        item = type_text(t.item_type)
        if item.startswith("table"):
            return "array of tables"
        return f"array of {item}s" if item in ("number", "integer", "string", "boolean") else f"array of {item}"
    if isinstance(t, mi.StructType):
        return "table"
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        if members and all(isinstance(m, mi.StructType) and m.tag_field for m in members):
            return "table (" + " | ".join(str(m.tag) for m in members if isinstance(m, mi.StructType)) + ")"
        return " or ".join(type_text(m) for m in members)
    return "value"


def _bare(t: Any) -> Any:
    return t.type if isinstance(t, mi.Metadata) else t


def example_value(t: Any) -> str:  # noqa: C901 - a dispatch on the schema's type kinds
    t = _bare(t)
    if isinstance(t, (mi.FloatType, mi.IntType)):
        lo = t.ge if t.ge is not None else t.gt
        hi = t.le if t.le is not None else t.lt
        v: float = 0 if lo is None and hi is None and isinstance(t, mi.FloatType) else 1
        if t.ge is not None and v < t.ge:
            v = t.ge
        if t.gt is not None and v <= t.gt:
            v = t.gt + 1
        if hi is not None and v >= hi:
            v = (lo + hi) / 2 if lo is not None else hi - 1
        return str(int(v)) if isinstance(t, mi.IntType) else _num(float(v)) if v != int(v) else f"{float(v):.1f}"
    if isinstance(t, mi.StrType):
        return '"name"'
    if isinstance(t, mi.BoolType):
        return "true"
    if isinstance(t, mi.LiteralType):
        return toml_literal(t.values[0])
    if isinstance(t, mi.TupleType):
        return "[" + ", ".join(example_value(i) for i in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return "[" + example_value(t.item_type) + "]"
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        return example_value(members[0]) if members else "..."
    return "..."


def declared_choices(cls: type, name: str) -> tuple[Any, ...] | None:
    """A Literal field's values in the order its Struct declares them (``msgspec.inspect`` sorts them)."""
    stack = [typing.get_type_hints(cls, include_extras=True)[name]]
    while stack:
        hint = stack.pop()
        if typing.get_origin(hint) is Literal:
            return typing.get_args(hint)
        stack.extend(typing.get_args(hint))
    return None


def _locate(  # noqa: C901 - a walk over the schema's type kinds that names where a value breaks it
    value: Any, t: Any, path: tuple[Any, ...], field: mi.Field | None, source: str, owner: type | None = None
) -> None:
    """Raise ``ScenarioError`` for the first place in ``value`` that type ``t`` refuses; else return."""
    hint = ""
    if isinstance(t, mi.Metadata):
        hint = (t.extra or {}).get("hint", "")
        t = t.type
    where = _dotted(path)
    name = field.encode_name if field is not None else where
    has_default = field is not None and field.default is not msgspec.NODEFAULT and field.default is not None
    default = f" (default {toml_literal(field.default)})" if has_default and field is not None else ""
    example = toml_literal(field.default) if has_default and field is not None else example_value(t)

    def wrong_type(expected: str) -> ScenarioError:
        fix = f"write e.g. {name} = {example}" if field is not None else f"give e.g. {example}"
        if expected == "an array of tables":
            fix = f"write [[{name}]] tables"
        return ScenarioError(where, f"{toml_literal(value)} is {_kind(value)}, not {expected}; {fix}", source)

    if isinstance(t, mi.AnyType):
        return
    if isinstance(t, mi.NoneType):
        if value is not None:
            raise wrong_type("empty")
        return
    if isinstance(t, mi.StructType):
        _locate_struct(value, t, path, source)
        return
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        if value is None and len(members) < len(t.types):
            return
        tagged = [m for m in members if isinstance(m, mi.StructType) and m.tag_field]
        if tagged and len(tagged) == len(members):
            if not isinstance(value, dict):
                raise wrong_type("a table")
            tag_field = tagged[0].tag_field
            tags = {m.tag: m for m in tagged}
            choices = ", ".join(str(k) for k in tags)
            if tag_field not in value:
                raise ScenarioError(
                    _dotted((*path, tag_field)), f"missing; set {tag_field} to one of: {choices}", source
                )
            if value[tag_field] not in tags:
                raise ScenarioError(
                    _dotted((*path, tag_field)), f"{toml_literal(value[tag_field])} is not one of: {choices}", source
                )
            _locate_struct(value, tags[value[tag_field]], path, source)
            return
        if len(members) == 1:
            _locate(value, _with_hint(members[0], hint), path, field, source, owner)
        return
    if isinstance(t, mi.LiteralType):
        if value not in t.values or isinstance(value, bool) != any(isinstance(v, bool) for v in t.values):
            allowed = (
                declared_choices(owner, field.name) if owner is not None and field is not None else None
            ) or t.values
            raise ScenarioError(
                where, f"{toml_literal(value)} is not one of: {', '.join(str(v) for v in allowed)}", source
            )
        return
    if isinstance(t, mi.BoolType):
        if not isinstance(value, bool):
            raise wrong_type("true or false")
        return
    if isinstance(t, (mi.IntType, mi.FloatType)):
        is_int = isinstance(t, mi.IntType)
        ok = isinstance(value, int) if is_int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise wrong_type("an integer" if is_int else "a number")
        low = (t.ge is not None and value < t.ge) or (t.gt is not None and value <= t.gt)
        high = (t.le is not None and value > t.le) or (t.lt is not None and value >= t.lt)
        if low or high:
            raise ScenarioError(
                where,
                f"{toml_literal(value)} must be {bounds_text(t)}{default}" + (f"; {hint}" if hint else ""),
                source,
            )
        if t.multiple_of is not None and value % t.multiple_of:
            raise ScenarioError(
                where, f"{toml_literal(value)} must be a multiple of {_num(t.multiple_of)}{default}", source
            )
        return
    if isinstance(t, mi.StrType):
        if not isinstance(value, str):
            raise wrong_type("a string")
        short = t.min_length is not None and len(value) < t.min_length
        long = t.max_length is not None and len(value) > t.max_length
        if short or long or (t.pattern is not None and re.search(t.pattern, value) is None):
            rule = hint or (
                f"it must match {t.pattern}" if t.pattern else f"give {t.min_length or 0} to {t.max_length} characters"
            )
            raise ScenarioError(where, f"{toml_literal(value)} is not allowed here; {rule}{default}", source)
        return
    if isinstance(t, mi.TupleType):
        if not isinstance(value, (list, tuple)):
            raise wrong_type(type_text(t))
        if len(value) != len(t.item_types):
            raise ScenarioError(
                where,
                f"{toml_literal(value)} has {len(value)} entr{'y' if len(value) == 1 else 'ies'}, not {len(t.item_types)}; "
                f"write e.g. {name} = {example}",
                source,
            )
        for k, (item, item_type) in enumerate(zip(value, t.item_types)):
            _locate(item, item_type, (*path, k), None, source)
        return
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        if not isinstance(value, (list, tuple)):
            raise wrong_type(f"an {type_text(t)}")
        n = len(value)
        if (t.min_length is not None and n < t.min_length) or (t.max_length is not None and n > t.max_length):
            raise ScenarioError(
                where, f"has {n} entries; give {t.min_length or 0} to {t.max_length or 'any number of'}", source
            )
        for k, item in enumerate(value):
            _locate(item, t.item_type, _item_path(path, k, item), None, source)
        return


def _with_hint(t: Any, hint: str) -> Any:
    return mi.Metadata(t, None, {"hint": hint}) if hint and not isinstance(t, mi.Metadata) else t


def _locate_struct(value: Any, t: mi.StructType, path: tuple[Any, ...], source: str) -> None:
    if not isinstance(value, dict):
        raise ScenarioError(
            _dotted(path),
            f"{toml_literal(value)} is {_kind(value)}, not a table; write its fields under [{_dotted(path)}]",
            source,
        )
    fields = {f.encode_name: f for f in t.fields}
    for key in value:
        if key != t.tag_field and key not in fields:
            where = _dotted((*path, key))
            raise ScenarioError(where, f"unknown field {key!r}; valid fields here are: {', '.join(fields)}", source)
    for name, f in fields.items():
        if name not in value:
            if f.required:
                item = _dotted(path) if path else "the file"
                raise ScenarioError(
                    _dotted((*path, name)),
                    f"missing; {item} needs {name} = {example_value(f.type)} ({type_text(f.type)})",
                    source,
                )
            continue
        _locate(value[name], f.type, (*path, name), f, source, t.cls)
