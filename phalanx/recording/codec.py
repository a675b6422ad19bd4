"""JSON encoding of wire messages for MCAP channels, and their JSON Schemas.

A recording stores every message as JSON (message encoding ``json``) with a JSON Schema per
message type (schema encoding ``jsonschema``), so the standard MCAP tools and Foxglove open it.
The encoding is msgspec's JSON of the Struct (the ``type`` tag included) except for the
float32 ``bytes`` fields, which are written as JSON arrays of numbers (shortest decimal that
reads back to the same float32) instead of base64 strings.

Which fields are float32 arrays is derived from the Struct annotations: every ``bytes`` field
of a Phalanx message is a raw little-endian float32 array (see :mod:`phalanx.wire.messages`).
"""

from __future__ import annotations

import json
from functools import cache
from typing import Any, cast

import msgspec
import numpy as np

from phalanx.errors import WireError
from phalanx.wire.messages import F32, MESSAGE_TYPES, Message, pack_f32

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_PREFIX = "phalanx."


@cache
def float32_fields(cls: type) -> tuple[str, ...]:
    """Names of the float32 array fields of message type ``cls`` (its ``bytes`` fields)."""
    info = cast(msgspec.inspect.StructType, msgspec.inspect.type_info(cls))
    return tuple(f.encode_name for f in info.fields if isinstance(f.type, msgspec.inspect.BytesType))


@cache
def message_tag(cls: type) -> str:
    """The ``type`` tag of message type ``cls`` (``"telemetry"``)."""
    return str(cast(msgspec.inspect.StructType, msgspec.inspect.type_info(cls)).tag)


_BY_TAG = {message_tag(c): c for c in MESSAGE_TYPES}
_BY_SCHEMA = {SCHEMA_PREFIX + c.__name__: c for c in MESSAGE_TYPES}


def schema_name(cls: type) -> str:
    """The MCAP schema name of message type ``cls`` (``"phalanx.Telemetry"``)."""
    return SCHEMA_PREFIX + cls.__name__


def type_for_schema(name: str) -> type | None:
    """The message type recorded under MCAP schema ``name``, or None if it is not a Phalanx one."""
    return _BY_SCHEMA.get(name)


@cache
def _schema_text(cls: type) -> bytes:
    full = msgspec.json.schema(cls)
    defs = dict(full.get("$defs", {}))
    schema = dict(defs.pop(cls.__name__))
    props = dict(schema["properties"])
    for name in float32_fields(cls):
        props[name] = {
            "type": "array",
            "items": {"type": "number"},
            "description": "float32 array, written as JSON numbers (raw little-endian float32 bytes on the wire)",
        }
    schema["properties"] = props
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
    if defs:
        schema["$defs"] = defs
    return json.dumps(schema, sort_keys=False).encode()


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema (a dict) of message type ``cls`` as recorded: float32 fields are arrays of numbers."""
    if cls not in MESSAGE_TYPES:
        raise WireError(f"{cls!r} is not a Phalanx message type; use one of phalanx.wire.messages.MESSAGE_TYPES")
    schema: dict[str, Any] = json.loads(_schema_text(cls))
    return schema


def json_schema_bytes(cls: type) -> bytes:
    """:func:`json_schema` as UTF-8 JSON text, ready for an MCAP Schema record."""
    if cls not in MESSAGE_TYPES:
        raise WireError(f"{cls!r} is not a Phalanx message type; use one of phalanx.wire.messages.MESSAGE_TYPES")
    return _schema_text(cls)


def _f32_list(data: bytes) -> list[float]:
    # Nine significant digits always read back to the same float32 (and are 3x faster to make
    # than numpy's shortest repr); float() keeps the JSON numbers short.
    return [float(f"{x:.9g}") for x in np.frombuffer(data, dtype=F32).tolist()]


def encode_json(msg: Message) -> bytes:
    """A message as recorded JSON bytes (float32 fields as arrays of numbers)."""
    cls = type(msg)
    if cls not in MESSAGE_TYPES:
        raise WireError(f"cannot record a {cls.__name__}; only phalanx.wire.messages types are recorded")
    try:
        obj = msgspec.to_builtins(msg, builtin_types=(bytes,))
    except TypeError as exc:
        raise WireError(f"cannot encode {cls.__name__}: {exc}; fields must hold plain Python values") from None
    for name in float32_fields(cls):
        obj[name] = _f32_list(obj[name])
    return msgspec.json.encode(obj)


def decode_json(data: bytes, cls: type | None = None) -> Message:  # noqa: C901 - the recorded message's checks in order, each raising its own WireError
    """A message from recorded JSON bytes; ``cls`` (or the ``type`` tag) picks the message type.

    Raises :class:`phalanx.errors.WireError` naming the problem if the JSON is not a valid message.
    """
    try:
        obj = msgspec.json.decode(data)
    except msgspec.DecodeError as exc:
        raise WireError(f"recorded message is not JSON: {exc}") from None
    except RecursionError:
        raise WireError("recorded message is JSON nested too deep to be a message") from None
    if not isinstance(obj, dict):
        raise WireError("recorded message is not a JSON object")
    if cls is None:
        cls = _BY_TAG.get(obj.get("type", ""))
        if cls is None:
            raise WireError(f"recorded message has unknown type tag {obj.get('type')!r}")
    for name in float32_fields(cls):
        if name in obj:
            value = obj[name]
            if not isinstance(value, list):
                raise WireError(f"{cls.__name__}.{name} must be a JSON array of numbers, got {type(value).__name__}")
            try:
                obj[name] = pack_f32(np.asarray(value, dtype=np.float64)) if value else b""
            except (TypeError, ValueError):
                raise WireError(f"{cls.__name__}.{name} must be a JSON array of numbers") from None
    try:
        return msgspec.convert(obj, cls)
    except msgspec.ValidationError as exc:
        raise WireError(f"recorded {cls.__name__} is invalid: {exc}") from None
    except RecursionError:
        raise WireError(f"recorded {cls.__name__} is nested too deep") from None
