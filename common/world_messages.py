"""The world's messages (contract: `arm/world`, `arm/world/state`, OBSTACLE): frozen dataclasses
with validation on construction and msgpack `to_bytes` / `from_bytes`, in the style of
`common/messages.py`. They are the contract's, so they live in `common` (the recorder's
schemas and docs/protocol.md know them); `hybrid_arm.collision.messages` re-exports them.

An obstacle is in frame A unless `frame` is "world" (then it stays put in the world while
`arm/base/odom` moves the arm). Sizes are checked against SI bounds: positive, finite, and no
larger than MAX_SIZE_M (a 1 km box is a typing error, not a greenhouse).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from common.errors import MessageError, TooLargeError
from common.fields import integer, number, optional, text, vector
from common.messages import Message

SHAPES = ("box", "cylinder", "halfspace")
FRAMES = ("A", "world")
OPS = ("get", "put", "remove", "replace")
ID_MAX_LEN = 64
MAX_SIZE_M = 100.0  # no side, radius or length beyond this
MAX_COORD_M = 1000.0  # no centre or point further than this from the origin
MAX_OBSTACLES = 1000  # a world with more is refused with too_large
MIN_NORM = 1e-9  # an axis or normal shorter than this has no direction


def _spec(check, default=None, required=True):
    meta = {"check": check, "keep_none": False}
    return field(metadata=meta) if required else field(default=default, metadata=meta)


def _schema(check, schema: dict) -> None:
    """The JSON Schema a validator accepts, for the recorder's MCAP schemas and
    docs/protocol.md (as common.fields' validators carry theirs)."""
    check.schema = schema


def _coords(length: int):
    inner = vector(length)

    def check(name: str, value: Any) -> tuple:
        out = inner(name, value)
        for i, v in enumerate(out):
            if abs(v) > MAX_COORD_M:
                raise MessageError(
                    f"{name}[{i}]", f"expected |value| <= {MAX_COORD_M:g} m, got {v:g}"
                )
        return out

    check.schema = inner.schema
    return check


def _sizes(name: str, value: Any) -> tuple:
    out = vector(3)(name, value)
    for i, v in enumerate(out):
        _size(f"{name}[{i}]", v)
    return out


def _size(name: str, value: Any) -> float:
    v = number()(name, value)
    if v <= 0 or v > MAX_SIZE_M:
        raise MessageError(name, f"expected a size in (0, {MAX_SIZE_M:g}] m, got {v:g}")
    return v


_SIZE_SCHEMA = {"type": "number", "exclusiveMinimum": 0, "maximum": MAX_SIZE_M}
_schema(_size, _SIZE_SCHEMA)
_schema(_sizes, {"type": "array", "minItems": 3, "maxItems": 3, "items": _SIZE_SCHEMA})


def _direction(name: str, value: tuple) -> tuple:
    norm = math.sqrt(sum(v * v for v in value))
    if norm < MIN_NORM:
        raise MessageError(name, f"expected a non-zero direction, norm is {norm:.3g}")
    return tuple(v / norm for v in value)


def _ident(name: str, value: Any) -> str:
    v = text(max_len=ID_MAX_LEN)(name, value)
    if not v:
        raise MessageError(name, "expected a non-empty id")
    return v


_schema(_ident, {"type": "string", "minLength": 1, "maxLength": ID_MAX_LEN})


@dataclass(frozen=True)
class BoxObstacle(Message):
    """A box: centre, full side lengths along its own axes, rotation [x, y, z, w] of those axes."""

    id: str = _spec(_ident)
    shape: str = _spec(text(("box",)))
    center: tuple = _spec(_coords(3))
    size: tuple = _spec(_sizes)
    rotation: tuple | None = _spec(optional(vector(4)), None, required=False)
    frame: str = _spec(text(FRAMES), "A", required=False)

    def validate(self) -> None:
        if self.rotation is not None:
            norm = math.sqrt(sum(v * v for v in self.rotation))
            if abs(norm - 1.0) > 1e-6:
                raise MessageError(
                    "rotation", f"expected a unit quaternion [x, y, z, w], norm is {norm:.9g}"
                )
            object.__setattr__(self, "rotation", tuple(v / norm for v in self.rotation))


@dataclass(frozen=True)
class CylinderObstacle(Message):
    """A solid cylinder (a pipe, a post, a beam): centre, axis direction, radius, full length."""

    id: str = _spec(_ident)
    shape: str = _spec(text(("cylinder",)))
    center: tuple = _spec(_coords(3))
    axis: tuple = _spec(vector(3))
    radius: float = _spec(_size)
    length: float = _spec(_size)
    frame: str = _spec(text(FRAMES), "A", required=False)

    def validate(self) -> None:
        object.__setattr__(self, "axis", _direction("axis", self.axis))


@dataclass(frozen=True)
class HalfspaceObstacle(Message):
    """Everything on the far side of a plane: the solid is {x : (x - point) . normal <= 0}, so a
    floor has its normal pointing up, into the free space."""

    id: str = _spec(_ident)
    shape: str = _spec(text(("halfspace",)))
    point: tuple = _spec(_coords(3))
    normal: tuple = _spec(vector(3))
    frame: str = _spec(text(FRAMES), "A", required=False)

    def validate(self) -> None:
        object.__setattr__(self, "normal", _direction("normal", self.normal))


Obstacle = BoxObstacle | CylinderObstacle | HalfspaceObstacle
_BY_SHAPE = {"box": BoxObstacle, "cylinder": CylinderObstacle, "halfspace": HalfspaceObstacle}


def obstacle_from_dict(data: Any, prefix: str = "") -> Obstacle:
    """One OBSTACLE map, by its `shape`; errors name the field with `prefix` (`obstacles[2].`)."""
    if isinstance(data, (BoxObstacle, CylinderObstacle, HalfspaceObstacle)):
        return data
    if not isinstance(data, dict):
        raise MessageError(
            prefix.rstrip(".") or "obstacle", f"expected a map, got {type(data).__name__}"
        )
    if "shape" not in data:
        raise MessageError(prefix + "shape", f"missing (required: one of {', '.join(SHAPES)})")
    shape = data["shape"]
    if not isinstance(shape, str) or shape not in _BY_SHAPE:
        raise MessageError(
            prefix + "shape", f"expected one of {', '.join(SHAPES)}, got {shape!r:.40}"
        )
    return _BY_SHAPE[shape].from_dict(data, prefix)


def obstacles_from_list(value: Any, name: str = "obstacles") -> tuple[Obstacle, ...]:
    """A list of OBSTACLE maps (possibly empty) with unique ids, each error naming its place."""
    if not isinstance(value, (list, tuple)):
        raise MessageError(name, f"expected a list, got {type(value).__name__}")
    if len(value) > MAX_OBSTACLES:
        raise TooLargeError(name, f"{len(value)} obstacles exceed the maximum of {MAX_OBSTACLES}")
    out, seen = [], {}
    for i, item in enumerate(value):
        obstacle = obstacle_from_dict(item, f"{name}[{i}].")
        if obstacle.id in seen:
            raise MessageError(
                f"{name}[{i}].id",
                f"duplicate id {obstacle.id!r} (also {name}[{seen[obstacle.id]}])",
            )
        seen[obstacle.id] = i
        out.append(obstacle)
    return tuple(out)


def _obstacle_list(name: str, value: Any) -> tuple[Obstacle, ...]:
    return obstacles_from_list(value, name)


# The recorder's MCAP schema and docs/protocol.md: a list of OBSTACLE maps (each shape's own
# fields are in its class's schema).
_schema(
    _obstacle_list,
    {
        "type": "array",
        "maxItems": MAX_OBSTACLES,
        "items": {
            "type": "object",
            "properties": {"shape": {"type": "string", "enum": list(SHAPES)}},
            "required": ["id", "shape"],
        },
    },
)


@dataclass(frozen=True)
class WorldRequest(Message):
    """A request on arm/world: get, put one obstacle (add or replace by id), remove by id,
    replace all. The field each op needs is required; the others are ignored."""

    op: str = _spec(text(OPS))
    obstacle: Any = _spec(None, None, required=False)
    id: str | None = _spec(optional(_ident), None, required=False)
    obstacles: Any = _spec(None, None, required=False)

    def validate(self) -> None:
        if self.op == "put":
            if self.obstacle is None:
                raise MessageError("obstacle", "missing (required for put)")
            if not isinstance(self.obstacle, Message):
                object.__setattr__(self, "obstacle", obstacle_from_dict(self.obstacle, "obstacle."))
        elif self.op == "remove" and self.id is None:
            raise MessageError("id", "missing (required for remove)")
        elif self.op == "replace":
            if self.obstacles is None:
                raise MessageError("obstacles", "missing (required for replace)")
            object.__setattr__(self, "obstacles", obstacles_from_list(self.obstacles))


@dataclass(frozen=True)
class WorldReply(Message):
    """Every reply on arm/world: the whole world after the request."""

    version: int = _spec(integer(0))
    obstacles: tuple = _spec(_obstacle_list)


@dataclass(frozen=True)
class WorldState(Message):
    """arm/world/state, on every change and at 1 Hz."""

    stamp_ns: int = _spec(integer(0))
    version: int = _spec(integer(0))
    obstacles: tuple = _spec(_obstacle_list)
