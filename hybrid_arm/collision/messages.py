"""The world's messages (OBSTACLE, arm/world, arm/world/state) live in common/world_messages.py:
they are the contract's, and the recorder's schemas and docs/protocol.md, which may import only
`common`, need them. Re-exported here, so `hybrid_arm.collision.messages` keeps working."""

from common.errors import MessageError, TooLargeError
from common.world_messages import (
    FRAMES,
    ID_MAX_LEN,
    MAX_COORD_M,
    MAX_OBSTACLES,
    MAX_SIZE_M,
    MIN_NORM,
    OPS,
    SHAPES,
    BoxObstacle,
    CylinderObstacle,
    HalfspaceObstacle,
    Obstacle,
    WorldReply,
    WorldRequest,
    WorldState,
    obstacle_from_dict,
    obstacles_from_list,
)

__all__ = [
    "FRAMES",
    "ID_MAX_LEN",
    "MAX_COORD_M",
    "MAX_OBSTACLES",
    "MAX_SIZE_M",
    "MIN_NORM",
    "OPS",
    "SHAPES",
    "BoxObstacle",
    "CylinderObstacle",
    "HalfspaceObstacle",
    "MessageError",
    "Obstacle",
    "TooLargeError",
    "WorldReply",
    "WorldRequest",
    "WorldState",
    "obstacle_from_dict",
    "obstacles_from_list",
]
