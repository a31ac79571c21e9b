"""Messages: round trips, frozen, schemas Foxglove can parse, evolution with defaults."""

from __future__ import annotations

import json

import msgspec
import pytest

from schemas.codec import decode, decode_as, encode, json_schema
from schemas.errors import SchemaMismatch
from schemas.keys import pose_key
from schemas.messages import MESSAGE_TYPES, Command, Formation, Pose, Slot


def test_roundtrip_and_tag() -> None:
    p = Pose(tick=3, t_ns=300_000_000, robot_id="r1", x_m=1.5, y_m=-2.0, theta_rad=0.1, v_mps=0.3, w_radps=-0.2)
    data = encode(p)
    assert json.loads(data)["type"] == "pose"
    assert decode_as(data, Pose) == p
    assert decode("fleet/default", pose_key("fleet/default", "r1"), data) == p


def test_frozen() -> None:
    c = Command(tick=1, t_ns=1, robot_id="r0", v_mps=0.1, w_radps=0.0)
    with pytest.raises(AttributeError):
        c.v_mps = 2.0  # type: ignore[misc]


def test_wrong_type_on_key_is_rejected() -> None:
    c = Command(tick=1, t_ns=1, robot_id="r0", v_mps=0.1, w_radps=0.0)
    with pytest.raises(SchemaMismatch):
        decode("fleet/default", pose_key("fleet/default", "r0"), encode(c))
    with pytest.raises(SchemaMismatch):
        decode_as(b"{not json", Pose)


def test_old_bytes_decode_with_new_defaults() -> None:
    old = b'{"type":"pose","tick":1,"t_ns":5,"robot_id":"r0","x_m":0,"y_m":0,"theta_rad":0,"v_mps":0,"w_radps":0}'
    assert decode_as(old, Pose).stalled is False


def _walk(node: object) -> list[dict]:
    out = []
    if isinstance(node, dict):
        out.append(node)
        for v in node.values():
            out += _walk(v)
    elif isinstance(node, list):
        for v in node:
            out += _walk(v)
    return out


@pytest.mark.parametrize("typ", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_schema_is_foxglove_friendly(typ: type) -> None:
    schema = json_schema(typ)
    text = json.dumps(schema)
    assert "$ref" not in text and "anyOf" not in text and "$defs" not in text
    for node in _walk(schema):
        if node.get("type") == "object":
            assert "properties" in node, node


def test_nested_schema_inlined() -> None:
    f = Formation(tick=0, t_ns=0, name="line", leader_id="r0", slots=(Slot(robot_id="r1", forward_m=-1, left_m=0),))
    schema = json_schema(Formation)
    items = schema["properties"]["slots"]["items"]
    assert items["type"] == "object" and "forward_m" in items["properties"]
    assert msgspec.json.decode(encode(f), type=Formation) == f
