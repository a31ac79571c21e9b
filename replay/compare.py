"""Pure comparison of two JSON messages: the first field whose values differ."""

from __future__ import annotations

from typing import Any

import msgspec

_DECODER = msgspec.json.Decoder()


def _show(v: Any) -> str:
    return "(none)" if v is _MISSING else msgspec.json.encode(v).decode()


_MISSING = object()


def _first(a: Any, b: Any, path: str) -> tuple[str, Any, Any] | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in [*a, *(k for k in b if k not in a)]:
            got = _first(a.get(k, _MISSING), b.get(k, _MISSING), f"{path}.{k}" if path else k)
            if got:
                return got
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i in range(max(len(a), len(b))):
            got = _first(a[i] if i < len(a) else _MISSING, b[i] if i < len(b) else _MISSING, f"{path}[{i}]")
            if got:
                return got
        return None
    same = type(a) is type(b) and a == b
    return None if same else (path or "(message)", a, b)


def first_difference(recorded: bytes, replayed: bytes) -> tuple[str, str, str] | None:
    """(field path, recorded value, replayed value) of the first difference, or None if equal bytes.

    Fields are visited in the recorded message's order. Values print as JSON (floats in full).
    Bytes that differ while every value is equal (key order, spacing) give field ``(bytes)``.
    """
    if recorded == replayed:
        return None
    try:
        got = _first(_DECODER.decode(recorded), _DECODER.decode(replayed), "")
    except msgspec.DecodeError:
        got = None
    if got is None:
        at = next((i for i, (x, y) in enumerate(zip(recorded, replayed, strict=False)) if x != y),
                  min(len(recorded), len(replayed)))
        return "(bytes)", f"byte {at} of {len(recorded)}", f"byte {at} of {len(replayed)}"
    path, a, b = got
    return path, _show(a), _show(b)
