"""Pure parts of replay: --set overrides, message comparison, canonical order, derivation, recovery."""

from __future__ import annotations

import io
import math
import random
import struct
from pathlib import Path

import msgspec
import pytest

from replay import foxglove as fg
from replay.canonical import TickBuffer, TickWriter, log_epoch_ns
from replay.compare import first_difference
from replay.derive import DeriveState, derive_tick
from replay.golden import golden_path
from replay.mcapio import LogWriter, read_log, read_metadata
from replay.recover import recover
from replay.spec import apply_sets, load_spec, param_paths, parameter_drift, to_toml
from schemas.codec import decode
from schemas.config import decode_scenario, load_scenario
from schemas.errors import FleetError
from tests.conftest import SCENARIOS

NS = "fleet/default"


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_scenario_survives_the_set_round_trip(path: Path) -> None:
    scn = load_scenario(path)
    assert decode_scenario(to_toml(msgspec.json.decode(msgspec.json.encode(scn)))) == scn
    assert apply_sets(scn, [f"seed={scn.seed}"]) == scn


def test_set_is_typed_and_reaches_nested_fields() -> None:
    scn = load_scenario(SCENARIOS / "diamond.toml")
    new = apply_sets(scn, ["follower.k1_ps=1.2", "leader.sonar_ids=[0, 7]", "robots[3].theta_deg=5",
                           "description=a b=c", "leader.escape=false"])
    assert new.follower.k1_ps == 1.2
    assert new.leader.sonar_ids == (0, 7)
    assert new.robots[3].theta_deg == 5.0
    assert new.description == "a b=c"
    assert new.leader.escape is False
    assert new.follower.k2_ps == scn.follower.k2_ps  # nothing else moved
    paths = param_paths(msgspec.json.decode(msgspec.json.encode(scn)))
    assert {"follower.k1_ps", "leader.cruise_mps", "robots[3].x_m", "goal.y_m"} <= set(paths)


@pytest.mark.parametrize(("item", "message"), [
    ("k1_ps=2", "did you mean 'follower.k1_ps'"),
    ("robots[9].x_m=1", "unknown parameter 'robots[9].x_m'"),
    ("seed=1.5", "Expected `int`, got `float`"),
    ("formation=blob", "unknown formation 'blob'"),
    ("robots[3].x_m=-0.2", "robot r3 starts 0.200 m from robot r0"),
])
def test_bad_set_names_the_problem(item: str, message: str) -> None:
    with pytest.raises(FleetError) as err:
        apply_sets(load_scenario(SCENARIOS / "diamond.toml"), [item])
    assert message in str(err.value)


def test_first_difference_names_the_field() -> None:
    a = b'{"type":"cmd","tick":3,"robot_id":"r1","v_mps":0.1,"w_radps":0.2}'
    assert first_difference(a, a) is None
    assert first_difference(a, a.replace(b"0.2", b"0.25")) == ("w_radps", "0.2", "0.25")
    assert first_difference(b'{"r":[1.0,2.0]}', b'{"r":[1.0]}') == ("r[1]", "2.0", "(none)")
    assert first_difference(b'{"x":1}', b'{"x":1.0}') == ("x", "1", "1.0")
    assert first_difference(b'{"x":1}', b'{"x": 1}')[0] == "(bytes)"


def golden_items(name: str) -> tuple[dict[str, dict[str, str]], list[tuple[str, object, bytes]]]:
    path = golden_path(name)
    raw = [(m.topic, decode(NS, m.topic, m.data), m.data) for m in read_log(path) if m.topic.startswith(NS)]
    return read_metadata(path), raw


def interleave(items: list, rng: random.Random) -> list:
    """A random arrival order of ``items`` that keeps each key's own order (as zenoh does)."""
    by_key: dict[str, list] = {}
    for item in items:
        by_key.setdefault(item[0], []).append(item)
    out = []
    while by_key:
        key = rng.choice(sorted(by_key))
        out.append(by_key[key].pop(0))
        if not by_key[key]:
            del by_key[key]
    return out


def record_in_order(meta: dict[str, dict[str, str]], arrivals: list, rng: random.Random) -> bytes:
    """What the recorder writes for messages arriving in ``arrivals`` order."""
    out = io.BytesIO()
    w = LogWriter(out, NS)
    for name, data in meta.items():
        w.metadata(name, data)
    buf, tw = TickBuffer(), TickWriter(w, epoch_ns=log_epoch_ns(meta))
    for key, msg, data in arrivals:
        buf.add(key, msg, data)
        if rng.random() < 0.3:
            tw.write_ready(buf.ready())
    tw.write_ready(buf.ready(everything=True))
    w.finish()
    return out.getvalue()


def test_arrival_order_does_not_change_the_file() -> None:
    """Any interleaving across keys, two ticks at a time (lockstep lets tick k+1 overtake k's
    last outputs), gives the golden file back byte for byte."""
    meta, raw = golden_items("two_robot_line")
    ticks = sorted({m.tick for _, m, _ in raw})
    files = []
    for seed in (1, 2, 3):
        rng = random.Random(seed)
        arrivals = []
        for k in ticks[::2]:
            arrivals += interleave([x for x in raw if x[1].tick in (k, k + 1)], rng)
        assert arrivals != raw
        files.append(record_in_order(meta, arrivals, rng))
    assert files[0] == files[1] == files[2] == golden_path("two_robot_line").read_bytes()


def test_derived_channels_are_deterministic_and_foxglove_valid() -> None:
    _, raw = golden_items("diamond")
    runs = []
    for _ in range(2):
        state, out = DeriveState(), []
        for t in sorted({m.tick for _, m, _ in raw}):
            msgs = [m for _, m, _ in raw if m.tick == t]
            state, got = derive_tick(state, msgs[0].t_ns, msgs)
            out += [(topic, msgspec.json.encode(s)) for topic, s in got]
        runs.append(out)
    assert runs[0] == runs[1]
    topics = {t for t, _ in runs[0]}
    assert {"/viz/scene/map", "/viz/tf", "/viz/scene/sonar", "/viz/path/r0", "/viz/formation_error/r3",
            "/viz/scene/slots", "/viz/log"} <= topics
    assert "/viz/formation_error/r0" not in topics  # the leader keeps no slot
    tf = msgspec.json.decode(next(d for t, d in runs[0] if t == "/viz/tf"), type=fg.FrameTransforms)
    assert [x.child_frame_id for x in tf.transforms] == ["r0", "r1", "r2", "r3"]
    for x in tf.transforms:
        q = x.rotation
        assert math.isclose(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w, 1.0, abs_tol=1e-12)
    scene = msgspec.json.decode(next(d for t, d in runs[0] if t == "/viz/scene/map"), type=fg.SceneUpdate)
    assert [e.id for e in scene.entities] == ["obstacles", "goal", "waypoints", "body/r0", "body/r1", "body/r2",
                                              "body/r3"]
    assert len(scene.entities[0].cylinders) == 5  # the diamond field's five posts
    assert all(c.color.a > 0 for e in scene.entities for c in e.cylinders)
    sonar = [msgspec.json.decode(d, type=fg.SceneUpdate) for t, d in runs[0] if t == "/viz/scene/sonar"]
    cones = [tri for s in sonar for e in s.entities for tri in e.triangles]
    assert cones and all(len(tri.points) % 3 == 0 and tri.color.a > 0 for tri in cones)
    ghosts = msgspec.json.decode(next(d for t, d in runs[0] if t == "/viz/scene/slots"), type=fg.SceneUpdate)
    assert [(e.id, e.frame_id, len(e.cylinders)) for e in ghosts.entities] == [("formation", "r0", 3)]
    logs = [msgspec.json.decode(d, type=fg.Log) for t, d in runs[0] if t == "/viz/log"]
    assert logs[0].message.startswith("start") and logs[0].level == 2


def test_formation_error_series_is_what_the_followers_reported() -> None:
    path = golden_path("diamond")
    reported = [msgspec.json.decode(m.data)["formation_error_m"] for m in read_log(path, [f"{NS}/robot/r2/state"])]
    series = [msgspec.json.decode(m.data)["error_m"] for m in read_log(path, ["/viz/formation_error/r2"])]
    assert series == reported
    assert len(series) == 121


def test_recover_keeps_every_complete_chunk_of_a_truncated_log(tmp_path: Path) -> None:
    path = golden_path("diamond")
    data = path.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)  # from the footer record
    original = [(m.topic, m.log_time_ns, m.sequence, m.data) for m in read_log(path)]
    kept_before = -1
    for cut in (summary_start // 5, summary_start // 2, summary_start - 100):
        broken = tmp_path / f"cut{cut}.mcap"
        broken.write_bytes(data[:cut])
        out = io.BytesIO()
        s = recover(broken, out)
        assert s.lost
        assert not s.complete
        assert s.discarded_bytes > 0
        fixed = tmp_path / f"fixed{cut}.mcap"
        fixed.write_bytes(out.getvalue())
        got = [(m.topic, m.log_time_ns, m.sequence, m.data) for m in read_log(fixed)]
        assert got == original[: len(got)]
        assert len(got) == s.messages > kept_before
        assert read_metadata(fixed) == read_metadata(path)
        kept_before = len(got)
    no_summary = tmp_path / "no_summary.mcap"
    no_summary.write_bytes(data[: summary_start + 50])  # the data section is whole: nothing is lost
    s = recover(no_summary, io.BytesIO())
    assert not s.lost
    assert s.messages == len(original)
    whole = io.BytesIO()
    s = recover(path, whole)
    assert not s.lost
    assert s.messages == len(original)
    assert whole.getvalue() == data  # a complete log comes back unchanged


def test_recover_skips_a_damaged_chunk_and_says_so(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    with open(golden_path("two_robot_line"), "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[2]  # type: ignore[union-attr]
    data = bytearray(golden_path("two_robot_line").read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0xFF  # one flipped byte inside a compressed chunk
    broken = tmp_path / "flip.mcap"
    broken.write_bytes(bytes(data))
    s = recover(broken, io.BytesIO())
    assert s.bad_chunks == 1
    assert s.lost
    assert s.complete


def test_recover_refuses_what_is_not_mcap(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(FleetError, match="not an MCAP file"):
        recover(junk, io.BytesIO())


def test_parameter_drift_names_defaults_that_changed_since_recording() -> None:
    spec = load_spec(golden_path("diamond"))
    assert parameter_drift(spec) == []
    then = msgspec.json.decode(spec.meta["parameters"])
    then["follower"]["k2_ps"] = 0.5  # as if the default had been 0.5 when the log was recorded
    old = msgspec.structs.replace(spec, meta={**spec.meta, "parameters": msgspec.json.encode(then).decode()})
    assert parameter_drift(old) == ["follower.k2_ps 0.5->1.0"]
    assert parameter_drift(old, ["follower.k2_ps=1.0"]) == []  # asked for on purpose
