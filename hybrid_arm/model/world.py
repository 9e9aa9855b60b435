"""The world file's obstacles (issue 16's `config/world.toml`, `hybrid_arm.collision.world`) as
the twin's fixed shapes: boxes, cylinders and half-spaces (MuJoCo planes, solid behind them)."""

from __future__ import annotations

import os

import mujoco
import numpy as np

from hybrid_arm.collision.messages import BoxObstacle, CylinderObstacle, HalfspaceObstacle
from hybrid_arm.collision.world import load_world_file
from hybrid_arm.model.mjcf import Obstacle

#: A half-space is drawn as an infinite plane with this grid spacing (m).
PLANE_GRID_M = 0.1


def _z_onto(direction) -> tuple[float, float, float, float]:
    """The rotation (w, x, y, z) that turns the z axis onto `direction`."""
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.asarray(direction, dtype=float))
    return tuple(float(v) for v in quat)


def obstacle_shape(o) -> Obstacle:
    """One obstacle of the world (already in frame A) as a shape of the twin."""
    if isinstance(o, BoxObstacle):
        x, y, z, w = o.rotation or (0.0, 0.0, 0.0, 1.0)
        return Obstacle(o.id, "box", tuple(o.center), tuple(s / 2 for s in o.size), (w, x, y, z))
    if isinstance(o, CylinderObstacle):
        size = (o.radius, o.length / 2)
        return Obstacle(o.id, "cylinder", tuple(o.center), size, _z_onto(o.axis))
    if isinstance(o, HalfspaceObstacle):
        return Obstacle(o.id, "plane", tuple(o.point), (0.0, 0.0, PLANE_GRID_M), _z_onto(o.normal))
    raise TypeError(f"not an obstacle: {o!r}")


def world_obstacles(path: str | os.PathLike, base_x_m: float = 0.0) -> tuple[Obstacle, ...]:
    """The obstacles of the world file at `path` in frame A, the base `base_x_m` along the rail
    (a ConfigError naming the file and field when the file is bad)."""
    return tuple(obstacle_shape(o) for o in load_world_file(path).in_frame_a(base_x_m))
