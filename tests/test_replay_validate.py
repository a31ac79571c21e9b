"""Every log the project writes reads back with mcap's indexed reader, has a summary, and each JSON
message validates against its channel's embedded schema; schemas stay inside what Foxglove parses."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader

from replay import foxglove as fg
from replay.golden import GOLDEN, golden_path
from replay.mcapio import LogWriter
from replay.recover import recover
from replay.resim import resim
from replay.spec import load_spec
from replay.validate import validate, validate_log, viewer_schema_problems, visual_problems
from schemas.codec import json_schema
from schemas.messages import MESSAGE_TYPES
from tests.conftest import run_fleet

NS = "fleet/default"
SCHEMA = {"type": "object", "required": ["n", "kind"], "properties": {
    "n": {"type": "integer", "minimum": 0}, "kind": {"enum": ["a", "b"]},
    "xs": {"type": "array", "items": {"type": "number"}}, "ok": {"type": "boolean"}}}


def test_validator_accepts_good_and_names_what_is_bad() -> None:
    assert validate(SCHEMA, {"n": 1, "kind": "a", "xs": [1, 2.5], "ok": True}) == []
    assert validate(SCHEMA, {"n": -1, "kind": "c"}) == ["$.n: -1 breaks minimum 0",
                                                        "$.kind: 'c' is not one of ['a', 'b']"]
    assert validate(SCHEMA, {"kind": "a", "xs": [1, "x"], "ok": 1}) == [
        "$: missing required field 'n'", "$.xs[1]: expected number, got str", "$.ok: expected boolean, got int"]
    assert validate(SCHEMA, {"n": True, "kind": "a"}) == ["$.n: expected integer, got bool"]
    assert validate(SCHEMA, [1]) == ["$: expected object, got list"]


def test_viewer_rules_reject_what_the_viewer_rejects() -> None:
    def prop(schema: dict) -> list[str]:
        return viewer_schema_problems({"type": "object", "properties": {"a": schema}})

    assert prop({"enum": ["event"]}) == ['$.a: unsupported type null (an enum or const needs a type beside it)']
    assert prop({"enum": [0, 1], "type": "integer"}) == []
    assert prop({"$ref": "#/$defs/A"}) == ["$.a: unsupported type null (a $ref: inline it)"]
    assert prop({"anyOf": [{"type": "string"}, {"type": "null"}]}) == ["$.a: unsupported type null"]
    assert prop({"type": ["string", "null"]}) == ['$.a: unsupported type ["string", "null"]']
    assert prop({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}) == [
        '$.a[]: unsupported type "array" for an array item']
    assert prop({"type": "array"}) == ["$.a: array without an items schema"]
    assert prop({"type": "object"}) == ["$.a: object without properties"]
    assert prop({"type": "object", "properties": {"b": {"enum": [1]}}})[0].startswith("$.a.b: unsupported type")
    assert prop({"type": "integer", "oneOf": [{"title": "A", "const": 0}, {"title": "B", "const": 1}]}) == []
    assert prop({"oneOf": [{"const": "x"}]}) == ["$.a: oneOf alternatives must all have number const values"]
    assert prop({"type": "string", "contentEncoding": "base64"}) == []
    assert viewer_schema_problems({"properties": {}}) == ['$: expected "type": "object", got null']
    assert visual_problems({"q": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.5}, "c": {"r": 1, "g": 1, "b": 1, "a": 0}}) == [
        "$.q: quaternion norm 0.5", "$.c: colour alpha 0"]


def test_validate_fails_a_log_whose_schema_the_viewer_rejects(tmp_path: Path) -> None:
    """An ``enum`` without ``type`` (what msgspec writes for a tag) and a ``$ref`` fail ``validate``."""
    bad = {"type": "object", "properties": {"type": {"enum": ["event"]}, "p": {"$ref": "#/$defs/P"}},
           "$defs": {"P": {"type": "object", "properties": {"x": {"type": "number"}}}}}
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = LogWriter(f, NS)
        w.write("bad", 0, b'{"type":"event","p":{"x":1}}', "bad.Type", json.dumps(bad).encode())
        w.finish()
    problems = validate_log(path).problems
    assert problems == ["schema bad.Type: $.type: unsupported type null (an enum or const needs a type beside it)",
                        "schema bad.Type: $.p: unsupported type null (a $ref: inline it)"]


@pytest.mark.parametrize("typ", [*MESSAGE_TYPES, fg.SceneUpdate, fg.FrameTransforms, fg.PosesInFrame, fg.Log,
                                 fg.FormationError], ids=lambda t: t.__name__)
def test_every_schema_is_one_the_viewer_parses(typ: type) -> None:
    schema = json_schema(typ)
    assert schema["type"] == "object"
    assert viewer_schema_problems(schema) == []
    text = json.dumps(schema)
    assert '"$ref"' not in text and '"$defs"' not in text


def test_foxglove_schema_names_and_fields() -> None:
    assert [fg.schema_name(t) for t in (fg.SceneUpdate, fg.FrameTransforms, fg.PosesInFrame)] == [
        "foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.PosesInFrame"]
    entity = json_schema(fg.SceneUpdate)["properties"]["entities"]["items"]["properties"]
    assert list(entity) == ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes",
                            "spheres", "cylinders", "lines", "triangles", "texts", "models"]
    assert list(entity["timestamp"]["properties"]) == ["sec", "nsec"]
    line = entity["lines"]["items"]["properties"]
    assert line["type"]["enum"] == [0, 1, 2]
    assert list(line)[:4] == ["type", "pose", "thickness", "scale_invariant"]
    tf = json_schema(fg.FrameTransforms)["properties"]["transforms"]["items"]["properties"]
    assert list(tf) == ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]


def assert_valid(path: Path) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.chunk_indexes
        assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count > 0
    rep = validate_log(path)
    assert rep.problems == []
    assert rep.messages == summary.statistics.message_count


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_logs_are_valid(name: str) -> None:
    assert_valid(golden_path(name))


def test_resim_and_recover_outputs_are_valid(tmp_path: Path) -> None:
    src = golden_path("leader_alone")
    new = tmp_path / "resim.mcap"
    with open(new, "wb") as f:
        resim(load_spec(src), f)
    assert_valid(new)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    fixed = tmp_path / "fixed.mcap"
    with open(fixed, "wb") as f:
        recover(broken, f)
    assert_valid(fixed)


def test_validate_command_reports_a_message_that_breaks_its_schema(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    with open(bad, "wb") as f:
        w = LogWriter(f, NS)
        w.write(f"{NS}/robot/r0/pose", 0, msgspec.json.encode({"type": "pose", "tick": 0, "t_ns": 0}))
        w.finish()
    proc = run_fleet("replay", "validate", str(golden_path("two_robot_line")), str(bad))
    assert proc.returncode == 3  # a log failed validation
    assert f"validate: {golden_path('two_robot_line')}: " in proc.stdout
    assert ": ok\n" in proc.stdout
    assert f"{NS}/robot/r0/pose #0: $: missing required field 'robot_id'" in proc.stdout
    with pytest.raises(AssertionError):
        assert_valid(bad)
