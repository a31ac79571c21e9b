"""Key expressions: valid zenoh keys, and KEY_TYPES covers every message type."""

from __future__ import annotations

import pytest
import zenoh

from schemas import keys
from schemas.messages import MESSAGE_TYPES

NS = "fleet/default"


def built() -> list[str]:
    return [keys.tick_key(NS), keys.map_key(NS), keys.pose_key(NS, "r1"), keys.sonar_key(NS, "r1"),
            keys.cmd_key(NS, "r1"), keys.state_key(NS, "r1"), keys.formation_key(NS),
            keys.formation_request_key(NS), keys.event_key(NS), keys.config_key(NS, "r1"), keys.run_key(NS),
            keys.alive_key(NS, "agent", "r1")]


@pytest.mark.parametrize("key", built())
def test_valid_canonical_keyexpr(key: str) -> None:
    assert str(zenoh.KeyExpr(key)) == key
    assert zenoh.KeyExpr(keys.all_key(NS)).intersects(zenoh.KeyExpr(key))


def test_key_types_cover_every_message() -> None:
    assert set(keys.KEY_TYPES.values()) == set(MESSAGE_TYPES)


def test_type_for_key() -> None:
    assert keys.type_for_key(NS, keys.pose_key(NS, "r3")).__name__ == "Pose"
    assert keys.type_for_key(NS, keys.cmd_key(NS, "r3")).__name__ == "Command"
    assert keys.type_for_key(NS, "fleet/other/robot/r1/pose") is None
    assert keys.type_for_key(NS, f"{NS}/robot/r1/unknown") is None
    assert keys.robot_of(keys.sonar_key(NS, "r7")) == "r7"


@pytest.mark.parametrize("bad", ["", "a//b", "a/*", "x/**", "a b", "/lead"])
def test_bad_namespace(bad: str) -> None:
    with pytest.raises(ValueError, match="bad namespace"):
        keys.check_ns(bad)
