"""The world: a versioned, immutable set of obstacles, and the changes the contract allows.

Every change returns a new World with the version one higher; a bad change raises a
MessageError naming the field and leaves the old world as it was (nothing is mutated), which
is what makes a put atomic. Obstacles in frame "world" stay put in the world while
`arm/base/odom` moves the arm: frame A sits at world x = odom.x, so in frame A they appear
shifted by -x along the rail (`World.in_frame_a`).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from common.errors import ConfigError, MessageError
from hybrid_arm.collision.messages import (
    MAX_OBSTACLES,
    BoxObstacle,
    CylinderObstacle,
    HalfspaceObstacle,
    Obstacle,
    TooLargeError,
    WorldReply,
    WorldRequest,
    obstacles_from_list,
)


@dataclass(frozen=True)
class World:
    """Obstacles by id, in the order they were first put, and the version of this set."""

    obstacles: tuple[Obstacle, ...] = ()
    version: int = 0

    def ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.obstacles)

    def get(self, obstacle_id: str) -> Obstacle | None:
        return next((o for o in self.obstacles if o.id == obstacle_id), None)

    def put(self, obstacle: Obstacle) -> World:
        """Add the obstacle, or replace the one with its id (keeping its place)."""
        if self.get(obstacle.id) is not None:
            kept = tuple(obstacle if o.id == obstacle.id else o for o in self.obstacles)
        elif len(self.obstacles) >= MAX_OBSTACLES:
            raise TooLargeError(
                "obstacle", f"the world already holds the maximum of {MAX_OBSTACLES} obstacles"
            )
        else:
            kept = self.obstacles + (obstacle,)
        return World(kept, self.version + 1)

    def remove(self, obstacle_id: str) -> World:
        if self.get(obstacle_id) is None:
            known = ", ".join(self.ids()) or "none"
            message = f"no obstacle {obstacle_id!r:.80} in the world (ids: {known:.300})"
            raise MessageError("id", message)
        return World(tuple(o for o in self.obstacles if o.id != obstacle_id), self.version + 1)

    def replace(self, obstacles: tuple[Obstacle, ...]) -> World:
        return World(obstacles_from_list(obstacles), self.version + 1)

    def apply(self, request: WorldRequest) -> World:
        """The world after a request (itself for get)."""
        if request.op == "put":
            return self.put(request.obstacle)
        if request.op == "remove":
            return self.remove(request.id)
        if request.op == "replace":
            return self.replace(request.obstacles)
        return self

    def reply(self) -> WorldReply:
        return WorldReply(version=self.version, obstacles=self.obstacles)

    def in_frame_a(self, base_x_m: float = 0.0) -> tuple[Obstacle, ...]:
        """Every obstacle in frame A with the base displaced base_x_m along the rail."""
        return tuple(shift(o, -base_x_m) if o.frame == "world" else o for o in self.obstacles)


def shift(obstacle: Obstacle, dx_m: float) -> Obstacle:
    """The obstacle moved dx_m along x, in frame A (frame set to "A")."""
    if isinstance(obstacle, HalfspaceObstacle):
        p = obstacle.point
        return dataclasses.replace(obstacle, point=(p[0] + dx_m, p[1], p[2]), frame="A")
    c = obstacle.center
    return dataclasses.replace(obstacle, center=(c[0] + dx_m, c[1], c[2]), frame="A")


def world_from_toml(data: dict, where: str = "world") -> World:
    """A World (version 1) from a world file's tables: `[[obstacles]]`, each an OBSTACLE."""
    unknown = sorted(set(data) - {"obstacles"})
    if unknown:
        raise ConfigError(
            f"{where}.{unknown[0]}", "unknown table; a world file holds [[obstacles]] only"
        )
    try:
        obstacles = obstacles_from_list(data.get("obstacles", []))
    except MessageError as exc:
        raise ConfigError(f"{where}: {exc.field}", exc.message) from None
    return World(obstacles, 1)


def load_world_file(path: str | os.PathLike) -> World:
    """Read and validate a world file; any problem is a ConfigError naming the file and field."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: {exc}") from exc
    return world_from_toml(data, str(path))


def load_collision_geometry(model, path: str | os.PathLike | None = None):
    """The arm's collision geometry: the defaults, overridden by the `[collision]` table of the
    arm model file at `path` (or $ARM_MODEL_CONFIG), as the arm model itself is read."""
    from common.config import ENV_VAR, load_overlaid_toml
    from hybrid_arm.collision.geometry import collision_geometry_from_dict

    data = load_overlaid_toml("common", "arm_model.toml", path or os.environ.get(ENV_VAR))
    return collision_geometry_from_dict(data.get("collision", {}), model)


__all__ = [
    "World",
    "BoxObstacle",
    "CylinderObstacle",
    "HalfspaceObstacle",
    "shift",
    "load_world_file",
    "world_from_toml",
    "load_collision_geometry",
]
