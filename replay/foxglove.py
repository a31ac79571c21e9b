"""Foxglove's own message schemas as msgspec Structs (JSON encoding), plus small builders.

Field names follow docs.foxglove.dev (message schemas): SceneUpdate, SceneEntity and its
primitives, FrameTransform(s), PosesInFrame. Every field is written (empty arrays included) so
Foxglove never meets a missing one. The channel's schema is generated from these Structs
(``schemas.codec.json_schema``); the schema *name* is what Foxglove keys on: ``foxglove.<Type>``.
Enums are plain integers (LineType: 0 strip, 1 loop, 2 list; deletion type: 0 id, 1 all; log
level 1-5), each with ``"type": "integer"`` beside its ``enum`` in the schema.
"""

from __future__ import annotations

from typing import Literal

import msgspec

from fleetmath import trig

NS_PER_S = 1_000_000_000


class Struct(msgspec.Struct, frozen=True, kw_only=True):
    """Base of the Foxglove Structs."""


class Time(Struct, frozen=True, kw_only=True):
    """A timestamp: whole seconds and nanoseconds."""

    sec: int
    nsec: int


class Vector3(Struct, frozen=True, kw_only=True):
    """A vector [m] (or scale factors)."""

    x: float
    y: float
    z: float


class Quaternion(Struct, frozen=True, kw_only=True):
    """A unit quaternion."""

    x: float
    y: float
    z: float
    w: float


class Pose(Struct, frozen=True, kw_only=True):
    """Position [m] and orientation."""

    position: Vector3
    orientation: Quaternion


class Color(Struct, frozen=True, kw_only=True):
    """RGBA colour, each 0-1 (alpha > 0 or the object is invisible)."""

    r: float
    g: float
    b: float
    a: float


class KeyValuePair(Struct, frozen=True, kw_only=True):
    """A string key and value."""

    key: str
    value: str


class ArrowPrimitive(Struct, frozen=True, kw_only=True):
    """An arrow along +x of its pose."""

    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class CubePrimitive(Struct, frozen=True, kw_only=True):
    """A box centred on its pose."""

    pose: Pose
    size: Vector3
    color: Color


class SpherePrimitive(Struct, frozen=True, kw_only=True):
    """A sphere or ellipsoid centred on its pose."""

    pose: Pose
    size: Vector3
    color: Color


class CylinderPrimitive(Struct, frozen=True, kw_only=True):
    """A cylinder centred on its pose, flat faces normal to z."""

    pose: Pose
    size: Vector3
    bottom_scale: float
    top_scale: float
    color: Color


class LinePrimitive(Struct, frozen=True, kw_only=True):
    """Points joined by lines (type 0 strip, 1 loop, 2 list)."""

    type: Literal[0, 1, 2]
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: tuple[Vector3, ...]
    color: Color
    colors: tuple[Color, ...] = ()
    indices: tuple[int, ...] = ()


class TriangleListPrimitive(Struct, frozen=True, kw_only=True):
    """Triangles, three points each."""

    pose: Pose
    points: tuple[Vector3, ...]
    color: Color
    colors: tuple[Color, ...] = ()
    indices: tuple[int, ...] = ()


class TextPrimitive(Struct, frozen=True, kw_only=True):
    """A text label."""

    pose: Pose
    billboard: bool
    font_size: float
    scale_invariant: bool
    color: Color
    text: str


class ModelPrimitive(Struct, frozen=True, kw_only=True):
    """A 3D model from a URL or embedded data (unused here; part of SceneEntity)."""

    pose: Pose
    scale: Vector3
    color: Color
    override_color: bool
    url: str
    media_type: str
    data: bytes


class SceneEntity(Struct, frozen=True, kw_only=True):
    """A visual element: primitives sharing one frame; replaces an entity with the same id."""

    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time
    frame_locked: bool
    metadata: tuple[KeyValuePair, ...] = ()
    arrows: tuple[ArrowPrimitive, ...] = ()
    cubes: tuple[CubePrimitive, ...] = ()
    spheres: tuple[SpherePrimitive, ...] = ()
    cylinders: tuple[CylinderPrimitive, ...] = ()
    lines: tuple[LinePrimitive, ...] = ()
    triangles: tuple[TriangleListPrimitive, ...] = ()
    texts: tuple[TextPrimitive, ...] = ()
    models: tuple[ModelPrimitive, ...] = ()


class SceneEntityDeletion(Struct, frozen=True, kw_only=True):
    """Removes earlier entities (type 0: the one with ``id``, 1: all)."""

    timestamp: Time
    type: Literal[0, 1]
    id: str


class SceneUpdate(Struct, frozen=True, kw_only=True):
    """Entities to add or replace and entities to delete."""

    deletions: tuple[SceneEntityDeletion, ...] = ()
    entities: tuple[SceneEntity, ...] = ()


class FrameTransform(Struct, frozen=True, kw_only=True):
    """Pose of ``child_frame_id`` in ``parent_frame_id``."""

    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class FrameTransforms(Struct, frozen=True, kw_only=True):
    """Several transforms at once."""

    transforms: tuple[FrameTransform, ...]


class PosesInFrame(Struct, frozen=True, kw_only=True):
    """Poses in one frame (a trajectory)."""

    timestamp: Time
    frame_id: str
    poses: tuple[Pose, ...]


class Log(Struct, frozen=True, kw_only=True):
    """A log line (``foxglove.Log``): level 1 debug, 2 info, 3 warning, 4 error, 5 fatal."""

    timestamp: Time
    level: int
    message: str
    name: str
    file: str
    line: int


class FormationError(Struct, frozen=True, kw_only=True):
    """One follower's formation (slot) error as the follower reported it, for a plot."""

    timestamp: Time
    tick: int
    robot_id: str
    error_m: float
    behaviour: str


FOXGLOVE_TYPES = (SceneUpdate, FrameTransforms, PosesInFrame, Log)
ZERO = Time(sec=0, nsec=0)


def schema_name(typ: type) -> str:
    """The schema name Foxglove recognises (``foxglove.SceneUpdate``), or ours for the rest."""
    return f"foxglove.{typ.__name__}" if typ in FOXGLOVE_TYPES else f"pioneer_fleet.{typ.__name__}"


def stamp(t_ns: int) -> Time:
    """A sim time [ns] as a Foxglove time."""
    return Time(sec=t_ns // NS_PER_S, nsec=t_ns % NS_PER_S)


def yaw(theta_rad: float) -> Quaternion:
    """The unit quaternion of a rotation by ``theta_rad`` about z."""
    return Quaternion(x=0.0, y=0.0, z=trig.sin(theta_rad / 2.0), w=trig.cos(theta_rad / 2.0))


IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def vec(x: float, y: float, z: float = 0.0) -> Vector3:
    """A vector with coordinates rounded to 0.1 mm (smaller logs, same picture)."""
    return Vector3(x=round(x, 4), y=round(y, 4), z=round(z, 4))


def pose(x: float, y: float, z: float = 0.0, theta_rad: float = 0.0) -> Pose:
    """A pose at (x, y, z) [m] turned ``theta_rad`` about z."""
    return Pose(position=vec(x, y, z), orientation=yaw(theta_rad) if theta_rad else IDENTITY)


def color(hex_rgb: str, a: float = 1.0) -> Color:
    """A colour from ``#rrggbb`` and an alpha (> 0)."""
    h = hex_rgb.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4))
    return Color(r=round(r, 4), g=round(g, 4), b=round(b, 4), a=a)
