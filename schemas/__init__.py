"""The wire contract of the fleet: messages, key expressions, codec and scenario config."""

from schemas.messages import (
    MESSAGE_TYPES,
    AgentState,
    Box,
    Circle,
    Command,
    Event,
    Formation,
    FormationRequest,
    Pose,
    Segment,
    Slot,
    SonarScan,
    Stamped,
    Tick,
    WorldMap,
)

__all__ = [
    "MESSAGE_TYPES",
    "AgentState",
    "Box",
    "Circle",
    "Command",
    "Event",
    "Formation",
    "FormationRequest",
    "Pose",
    "Segment",
    "Slot",
    "SonarScan",
    "Stamped",
    "Tick",
    "WorldMap",
]
