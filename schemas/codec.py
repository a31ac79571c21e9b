"""Encoding and typed decoding of wire messages; JSON Schemas Foxglove can parse.

The wire format is msgspec JSON. One Encoder and one Decoder per type are built once and
reused. ``decode`` picks the decoder from the key (schemas.keys.KEY_TYPES), so a message of
the wrong type on a key fails to decode.
"""

from __future__ import annotations

import copy
import inspect
from typing import Any, TypeVar

import msgspec

from schemas.errors import SchemaMismatch
from schemas.keys import type_for_key
from schemas.messages import MESSAGE_TYPES, Stamped

T = TypeVar("T", bound=Stamped)

_ENCODER = msgspec.json.Encoder()
_DECODERS: dict[type, msgspec.json.Decoder[Any]] = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES}


def encode(msg: msgspec.Struct) -> bytes:
    """Encode a message (or any Struct) as compact JSON bytes."""
    return _ENCODER.encode(msg)


def decoder(typ: type[T]) -> msgspec.json.Decoder[T]:
    """The one shared msgspec Decoder of ``typ`` (built once): for hot loops that handle msgspec's
    own errors (``replay check``); everything else calls :func:`decode_as`."""
    dec = _DECODERS.get(typ)
    if dec is None:
        dec = _DECODERS.setdefault(typ, msgspec.json.Decoder(typ))
    return dec


def decode_as(data: bytes, typ: type[T]) -> T:
    """Decode ``data`` as message type ``typ``.

    Raises:
        SchemaMismatch: the bytes are not a valid ``typ``.
    """
    dec = decoder(typ)
    try:
        return dec.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise SchemaMismatch(f"not a valid {typ.__name__}: {exc}") from None


def decode(ns: str, key: str, data: bytes) -> Stamped:
    """Decode a message received on ``key`` with the type that key carries.

    Raises:
        SchemaMismatch: unknown key or bytes that do not decode as its type.
    """
    typ = type_for_key(ns, key)
    if typ is None:
        raise SchemaMismatch(f"no message type is known for key {key!r}")
    return decode_as(data, typ)


def _enum_type(values: list[Any]) -> str:
    """The JSON type of an ``enum``'s values: string, integer, number or boolean."""
    if all(isinstance(v, bool) for v in values):
        return "boolean"
    if all(isinstance(v, str) for v in values):
        return "string"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "integer"
    return "number"


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        if "$ref" in node:
            name = node["$ref"].rsplit("/", 1)[-1]
            return _inline(copy.deepcopy(defs[name]), defs)
        out = {k: inspect.cleandoc(v) if k == "description" and isinstance(v, str) else _inline(v, defs)
               for k, v in node.items()}
        if "type" not in out and ("enum" in out or "const" in out):
            out["type"] = _enum_type(out["enum"] if "enum" in out else [out["const"]])
        return out
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def json_schema(typ: type) -> dict[str, Any]:
    """JSON Schema of a Struct type that Foxglove's viewer parses: self-contained, every field typed.

    Every ``$ref`` is inlined (no ``$defs``), and every ``enum`` or ``const`` (msgspec's tag
    field, ``Literal`` fields) gets the ``type`` of its values beside it: the viewer's parser
    switches on ``type`` and rejects the whole channel without it. It also wants every object
    to carry ``properties`` and takes no ``anyOf``; messages have no Optional fields for that
    reason. ``replay.validate.viewer_schema_problems`` checks a schema against those rules.
    Descriptions are dedented here (msgspec < 0.19 keeps the docstring's indentation), so every
    allowed msgspec version writes the same schema bytes into a log.
    """
    raw = msgspec.json.schema(typ)
    defs = raw.pop("$defs", {})
    return _inline(raw, defs)
