"""The client library for other hosts: `Arm` (blocking) and `AsyncArm` (asyncio) over the
contract (docs/protocol.md), typed results and one exception per error code."""

from hybrid_arm.client.aio import AsyncArm, AsyncGoal
from hybrid_arm.client.arm import Arm
from hybrid_arm.client.errors import (
    ArgumentError,
    ArmClientError,
    BadRequest,
    Busy,
    ClientClosed,
    Collision,
    Disconnected,
    GoalLost,
    GoalRefused,
    IncompatibleStack,
    Internal,
    InvalidTransition,
    NoPath,
    NotReady,
    RequestError,
    TooLarge,
    Unavailable,
)
from hybrid_arm.client.goal import Goal
from hybrid_arm.client.streams import Stream
from hybrid_arm.client.types import IKResult, Jogger, Joints, Pose

__all__ = [
    "Arm",
    "AsyncArm",
    "AsyncGoal",
    "Goal",
    "IKResult",
    "Joints",
    "Jogger",
    "Pose",
    "Stream",
    "ArgumentError",
    "ArmClientError",
    "BadRequest",
    "Busy",
    "ClientClosed",
    "Collision",
    "Disconnected",
    "GoalLost",
    "GoalRefused",
    "IncompatibleStack",
    "Internal",
    "InvalidTransition",
    "NoPath",
    "NotReady",
    "RequestError",
    "TooLarge",
    "Unavailable",
]
