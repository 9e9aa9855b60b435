"""`AsyncArm`: the same calls as `Arm`, awaited. Each blocking call runs in a worker thread (the
Zenoh session is thread-safe); a goal's statuses are an async iterator."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import AsyncIterator
from typing import Any

from common.messages import MotionCancelReply, MotionStatus
from hybrid_arm.client.arm import Arm
from hybrid_arm.client.goal import Goal

_MOVES = ("move_joint", "move_linear", "reorient", "duck", "reach", "stop")


class AsyncGoal:
    def __init__(self, goal: Goal):
        self.goal = goal

    goal_id = property(lambda self: self.goal.goal_id)
    status = property(lambda self: self.goal.status)
    done = property(lambda self: self.goal.done)
    duration = property(lambda self: self.goal.duration)
    plan = property(lambda self: self.goal.plan)

    async def wait(self, timeout: float | None = None) -> MotionStatus:
        return await asyncio.to_thread(self.goal.wait, timeout)

    async def cancel(self) -> MotionCancelReply:
        return await asyncio.to_thread(self.goal.cancel)

    async def statuses(self, timeout: float | None = None) -> AsyncIterator[MotionStatus]:
        iterator = self.goal.statuses(timeout)
        while True:
            status = await asyncio.to_thread(next, iterator, None)
            if status is None:
                return
            yield status


class AsyncArm:
    """`async with await AsyncArm.connect(...) as arm: await arm.move_linear(...)`."""

    def __init__(self, arm: Arm):
        self.arm = arm

    @classmethod
    async def connect(cls, endpoint: str | None = None, **kwargs) -> AsyncArm:
        return cls(await asyncio.to_thread(functools.partial(Arm.connect, endpoint, **kwargs)))

    async def __aenter__(self) -> AsyncArm:
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        await asyncio.to_thread(self.arm.close)

    async def hold_pose(self, **kwargs) -> AsyncGoal:
        return AsyncGoal(await asyncio.to_thread(functools.partial(self.arm.hold_pose, **kwargs)))

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.arm, name)
        if not callable(attr) or name in (
            "jogging",
            "stream_joints",
            "stream_tool",
            "faults",
            "jog",
            "base_odom",
        ):
            return attr  # properties, and the calls that never block
        if name in _MOVES:

            async def move(
                *args, asynchronous: bool = False, timeout_s: float | None = None, **kwargs
            ) -> AsyncGoal:
                goal = AsyncGoal(
                    await asyncio.to_thread(
                        functools.partial(attr, *args, asynchronous=True, **kwargs)
                    )
                )
                if not asynchronous:
                    await goal.wait(timeout_s)
                return goal

            return move

        async def call(*args, **kwargs):
            return await asyncio.to_thread(functools.partial(attr, *args, **kwargs))

        return call
