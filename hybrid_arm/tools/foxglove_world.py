"""The world's obstacles as Foxglove sees them (issue 16): one scene entity per obstacle, and
the transform that places frame A in the world frame. Pure: messages in, descriptions and
Foxglove messages out, no I/O.

    world                 the world frame (`"frame": "world"` obstacles stay put in it)
    +- A                  frame A sits at world x = arm/base/odom's x (0 before any odometry)

A box is a cube turned by its rotation, a cylinder a cylinder along its axis, a half-space a
large thin slab whose top face is the plane (the solid side is below the face, the normal
points up out of it), drawn translucent so the arm stays visible through a floor or a wall.

The drawing is pure; `WorldChannel` logs it (on `/world`, the frame on `/tf`) for ArmChannels.
"""

from __future__ import annotations

import numpy as np
from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate

from common.world_messages import BoxObstacle, CylinderObstacle, HalfspaceObstacle
from hybrid_arm.tools import foxglove_scene as scene

FRAME_WORLD = "world"
TOPIC_WORLD, TOPIC_TF = "/world", "/tf"  # as foxglove_export's
ENTITY_PREFIX = "obstacle/"
#: A half-space is drawn as a slab this wide and this thick (m): it only needs to look infinite
#: next to a rail of a few metres.
PLANE_SIZE_M = 10.0
PLANE_THICKNESS_M = 0.01
LABEL_LIFT_M = 0.05  # the id floats this far above a box's or cylinder's centre

COLORS: dict[str, scene.Color] = {
    "box": (0.6, 0.42, 0.25, 0.8),
    "cylinder": (0.55, 0.55, 0.6, 0.8),
    "halfspace": (0.4, 0.6, 0.4, 0.25),
    "label": (1.0, 1.0, 1.0, 1.0),
}


def frame_of(obstacle) -> str:
    return FRAME_WORLD if obstacle.frame == "world" else scene.FRAME_A


def obstacle_shape(obstacle) -> scene.Shape:
    """The obstacle's primitive in its frame (A or world)."""
    color = COLORS[obstacle.shape]
    if isinstance(obstacle, BoxObstacle):
        rotation = obstacle.rotation or scene.IDENTITY_Q
        return scene.Shape("box", scene._vec(obstacle.center), obstacle.size, color, rotation)
    if isinstance(obstacle, CylinderObstacle):
        diameter = 2 * obstacle.radius
        return scene.Shape(
            "cylinder",
            scene._vec(obstacle.center),
            (diameter, diameter, obstacle.length),
            color,
            scene._z_to(np.asarray(obstacle.axis, dtype=float)),
        )
    if isinstance(obstacle, HalfspaceObstacle):
        normal = np.asarray(obstacle.normal, dtype=float)
        center = np.asarray(obstacle.point, dtype=float) - normal * PLANE_THICKNESS_M / 2
        return scene.Shape(
            "box",
            scene._vec(center),
            (PLANE_SIZE_M, PLANE_SIZE_M, PLANE_THICKNESS_M),
            color,
            scene._z_to(normal),
        )
    raise ValueError(f"obstacle.shape: {type(obstacle).__name__} is not box, cylinder, halfspace")


def obstacle_body(obstacle) -> scene.Body:
    """One entity per obstacle, `obstacle/<id>`, with its id as a label (none on a plane)."""
    shape = obstacle_shape(obstacle)
    shapes: tuple[scene.Shape, ...] = (shape,)
    if not isinstance(obstacle, HalfspaceObstacle):
        x, y, z = shape.position
        lift = shape.size[2] / 2 + LABEL_LIFT_M if isinstance(obstacle, BoxObstacle) else 0.0
        label = scene.Shape("text", (x, y, z + lift), color=COLORS["label"], text=obstacle.id)
        shapes += (label,)
    return scene.Body(ENTITY_PREFIX + obstacle.id, frame_of(obstacle), shapes)


def world_update(obstacles, stamp_ns: int):
    """A SceneUpdate that replaces every obstacle drawn before by these (deletions first, as
    Foxglove applies them), so a removed obstacle disappears."""
    return SceneUpdate(
        deletions=[
            SceneEntityDeletion(
                timestamp=scene.timestamp(stamp_ns), type=SceneEntityDeletionType.All
            )
        ],
        entities=[scene.scene_entity(obstacle_body(o), stamp_ns) for o in obstacles],
    )


def base_transform(base_x_m: float, stamp_ns: int):
    """world -> A: frame A at x = the base's odometry along the rail."""
    link = scene.LinkTransform(
        FRAME_WORLD, scene.FRAME_A, (float(base_x_m), 0.0, 0.0), (0, 0, 0, 1)
    )
    return scene.frame_transforms([link], stamp_ns)


class WorldChannel:
    """`/world`: the obstacles again whenever the world changes (not at its 1 Hz repeats) and
    with every periodic scene; world -> A on the arm's /tf with each world and, thinned to the
    transform rate, with the odometry. `log(channel, topic, message, t_ns)` logs and counts."""

    def __init__(self, context, tf_channel, log, transform_period_ns: int):
        from foxglove.channels import SceneUpdateChannel

        self.scene = SceneUpdateChannel(TOPIC_WORLD, context=context)
        self.tf, self.log = tf_channel, log
        self.obstacles: tuple | None = None  # None: no world received
        self.base_x_m = 0.0
        self.period_ns, self._odom_ns = transform_period_ns, None

    def state(self, ws, t_ns: int) -> None:
        if self.obstacles != tuple(ws.obstacles):
            self.obstacles = tuple(ws.obstacles)
            self.resend(t_ns)

    def odom(self, odom, t_ns: int) -> None:
        self.base_x_m = odom.x
        last = self._odom_ns
        if last is None or not last <= t_ns < last + self.period_ns:  # due, or time went back
            self._odom_ns = t_ns
            self.log(self.tf, TOPIC_TF, base_transform(self.base_x_m, odom.stamp_ns), t_ns)

    def resend(self, t_ns: int) -> None:
        if self.obstacles is None:
            return
        self.log(self.scene, TOPIC_WORLD, world_update(self.obstacles, t_ns), t_ns)
        self.log(self.tf, TOPIC_TF, base_transform(self.base_x_m, t_ns), t_ns)
