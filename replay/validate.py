"""Log validation: reads back with mcap's indexed reader, has a summary, every message fits its schema.

``jsonschema`` is not a dependency, so this checks the structural subset our schemas use:
``type``, ``properties``, ``required``, ``items``, ``enum``, ``minimum``/``maximum`` (and the
exclusive forms). It also checks every schema with the Foxglove viewer's own rules
(``viewer_schema_problems``, a port of its JSON Schema parser: what it rejects, the viewer
rejects the channel for) and what the viewer needs of a message (unit quaternions, colours with
alpha > 0), since a violation makes objects silently vanish.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.reader import make_reader

from schemas.errors import FleetError

_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,), "array": (list,), "string": (str,), "number": (int, float), "integer": (int,),
    "boolean": (bool,), "null": (type(None),),
}


def _type_ok(value: Any, types: str | list[str]) -> bool:
    for t in [types] if isinstance(types, str) else types:
        if isinstance(value, bool) and t in ("number", "integer"):
            continue  # JSON true is not a number
        if isinstance(value, _TYPES.get(t, ())):
            return True
    return False


def _bounds(schema: dict[str, Any], value: Any, path: str) -> list[str]:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return []
    checks = (("minimum", lambda b: value >= b), ("maximum", lambda b: value <= b),
              ("exclusiveMinimum", lambda b: value > b), ("exclusiveMaximum", lambda b: value < b))
    return [f"{path}: {value} breaks {k} {schema[k]}" for k, ok in checks if k in schema and not ok(schema[k])]


def validate(schema: dict[str, Any], value: Any, path: str = "$") -> list[str]:
    """Every way ``value`` breaks ``schema`` (the subset above), as ``path: problem`` lines."""
    if "type" in schema and not _type_ok(value, schema["type"]):
        return [f"{path}: expected {schema['type']}, got {type(value).__name__}"]
    if "enum" in schema and value not in schema["enum"]:
        return [f"{path}: {value!r} is not one of {schema['enum']}"]
    errs = _bounds(schema, value, path)
    if isinstance(value, dict):
        props = schema.get("properties", {})
        errs += [f"{path}: missing required field {k!r}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            if k in props:
                errs += validate(props[k], v, f"{path}.{k}")
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i, v in enumerate(value):
            errs += validate(schema["items"], v, f"{path}[{i}]")
    return errs


_SCALARS = ("boolean", "string", "number", "integer")


def _field_problems(fs: Any, where: str) -> list[str]:
    """What the viewer's parser says of one property schema (see ``viewer_schema_problems``)."""
    if not isinstance(fs, dict):
        return [f"{where}: property schema is not an object"]
    if "oneOf" in fs:
        alts = fs["oneOf"]
        ok = isinstance(alts, list) and all(isinstance(a, dict) and isinstance(a.get("const"), (int, float))
                                            and not isinstance(a.get("const"), bool) for a in alts)
        return [] if ok else [f"{where}: oneOf alternatives must all have number const values"]
    typ = fs.get("type")
    if typ == "string" and fs.get("contentEncoding") not in (None, "base64"):
        return [f"{where}: unsupported contentEncoding {fs['contentEncoding']!r}"]
    if typ in _SCALARS:
        return []
    if typ == "object":
        return viewer_schema_problems(fs, where)
    if typ == "array":
        return _items_problems(fs.get("items"), where)
    hint = " (a $ref: inline it)" if "$ref" in fs else " (an enum or const needs a type beside it)" if (
        "enum" in fs or "const" in fs) else ""
    return [f"{where}: unsupported type {json.dumps(typ)}{hint}"]


def _items_problems(items: Any, where: str) -> list[str]:
    if not isinstance(items, dict):
        return [f"{where}: array without an items schema"]
    typ = items.get("type")
    if typ == "string" and "contentEncoding" in items:
        return [f"{where}[]: contentEncoding in an array item is unsupported"]
    if typ in _SCALARS:
        return []
    if typ == "object":
        return viewer_schema_problems(items, f"{where}[]")
    return [f"{where}[]: unsupported type {json.dumps(typ)} for an array item"]


def viewer_schema_problems(schema: Any, where: str = "$") -> list[str]:
    """What the Foxglove viewer's JSON Schema parser rejects in a channel's schema, one line each.

    A port of the rules ``parseJsonSchema`` (``@foxglove/mcap-support``, run by Foxglove Studio
    and Lichtblick when a channel is opened) enforces; any one of them fails the whole channel:
    the root and every nested object has ``"type": "object"`` and ``properties``; every
    property either has ``oneOf`` alternatives that all carry a number ``const``, or a ``type``
    that is one string among boolean, string (no ``contentEncoding`` but base64), number,
    integer, object, or array; an array has an ``items`` schema whose type is one of boolean,
    string (no ``contentEncoding``), number, integer, object. So a property with an ``enum``
    and no ``type``, a ``$ref``, ``anyOf``, a ``"null"`` type, a list of types or an array of
    arrays is rejected.
    """
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = json.dumps(schema.get("type")) if isinstance(schema, dict) else type(schema).__name__
        return [f'{where}: expected "type": "object", got {got}']
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{where}: object without properties"]
    return [p for name, fs in props.items() for p in _field_problems(fs, f"{where}.{name}")]


def visual_problems(value: Any, path: str = "$") -> list[str]:
    """Quaternions that are not unit and colours with alpha <= 0, anywhere in a message."""
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in visual_problems(v, f"{path}[{i}]")]
    if not isinstance(value, dict):
        return []
    errs = []
    if set(value) == {"x", "y", "z", "w"}:
        norm = math.sqrt(sum(float(value[k]) * float(value[k]) for k in "xyzw"))
        if abs(norm - 1.0) > 1e-9:
            errs.append(f"{path}: quaternion norm {norm}")
    if set(value) == {"r", "g", "b", "a"} and not value["a"] > 0:
        errs.append(f"{path}: colour alpha {value['a']}")
    for k, v in value.items():
        errs += visual_problems(v, f"{path}.{k}")
    return errs


@dataclass
class LogReport:
    """What validating a log found."""

    messages: int = 0
    channels: int = 0
    problems: list[str] = field(default_factory=list)
    truncated: bool = False
    """The file is cut short or has no summary: ``fleet replay recover`` can salvage it."""


def _cut_short(path: str | Path) -> bool:
    """True when an MCAP file (right magic at the start) lacks the closing magic: a recording that did not finish."""
    from replay.mcapio import MAGIC

    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        f.seek(max(0, f.seek(0, 2) - len(MAGIC)))
        return head == MAGIC and f.read(len(MAGIC)) != MAGIC


def _damage(path: str | Path) -> list[str]:
    """Problems of the data section itself: chunks failing their CRC, records that lost their boundaries."""
    from replay.recover import integrity

    s = integrity(path)
    out = []
    if s.bad_chunks:
        out.append(f"damaged: {s.bad_chunks} chunk(s) fail their CRC or do not decompress")
    if s.resyncs > s.bad_chunks:
        out.append(f"damaged: record boundaries lost {s.resyncs - s.bad_chunks} time(s) ({s.discarded_bytes} bytes)")
    if not s.complete and not out:
        out.append("the data section has no end record")
    return out


def _broken(path: str | Path) -> LogReport | None:
    """A report for a log cut short or damaged (``recover`` can salvage it), else None."""
    if _cut_short(path):
        return LogReport(problems=["cut short: no footer (a recording that did not finish)"], truncated=True)
    if damage := _damage(path):
        return LogReport(problems=damage, truncated=True)
    return None


def validate_log(path: str | Path, limit: int = 20) -> LogReport:
    """Read ``path`` with mcap's indexed reader; check summary, schemas and every message.

    Raises:
        FleetError: the file cannot be read as MCAP at all.
    """
    rep = LogReport()
    try:
        if (broken := _broken(path)) is not None:
            return broken
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                return LogReport(problems=["no summary section"], truncated=True)
            rep.channels = len(summary.channels)
            schemas = {sid: json.loads(s.data) for sid, s in summary.schemas.items()}
            for sid, sch in schemas.items():
                rep.problems += [f"schema {summary.schemas[sid].name}: {p}" for p in viewer_schema_problems(sch)]
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                rep.messages += 1
                if len(rep.problems) >= limit:
                    continue
                where = f"{channel.topic} #{msg.sequence}"
                try:
                    value = msgspec.json.decode(msg.data)  # strict JSON: no NaN or Infinity
                except msgspec.DecodeError as exc:
                    rep.problems.append(f"{where}: not JSON: {exc}")
                    continue
                errs = validate(schemas[schema.id], value) if schema else ["no schema"]
                rep.problems += [f"{where}: {e}" for e in errs + visual_problems(value)]
            if summary.statistics and summary.statistics.message_count != rep.messages:
                rep.problems.append(f"statistics say {summary.statistics.message_count} messages, read {rep.messages}")
    except OSError as exc:
        raise FleetError(f"{path}: cannot read log: {exc.strerror or exc}") from None
    except Exception as exc:  # mcap raises several unrelated types for a damaged file
        raise FleetError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None
    return rep
