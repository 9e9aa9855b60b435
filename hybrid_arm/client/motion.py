"""Arm's motion goals: submit, move_joint, move_linear, reorient, duck, reach, hold_pose, stop,
cancel.

A part of `Arm` (hybrid_arm/client/arm.py): a goal is sent through its query helper, and the
arm/motion/status samples it receives are fed to their Goal here.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from common.errors import MessageError
from common.keys import Keys
from common.messages import (
    MotionCancel,
    MotionCancelReply,
    MotionGoal,
    MotionGoalReply,
    MotionStatus,
)
from hybrid_arm.client import errors
from hybrid_arm.client.goal import Goal
from hybrid_arm.client.types import _argument, _floats


class Motions:
    """Motion goals and their statuses, for `Arm`."""

    keys: Keys
    _changed: threading.Condition
    _goals: dict[str, Goal]
    _early: deque[MotionStatus]
    _query: Callable[..., Any]

    def _goal(self, fields: dict, asynchronous: bool, timeout_s: float | None) -> Goal:
        request = _argument(lambda: MotionGoal(**fields))
        reply = MotionGoalReply.from_dict(self._query(self.keys.motion_goal, request.to_dict()))
        if not reply.accepted:
            raise errors.GoalRefused(reply.reason, reply.message)
        goal = Goal(reply.goal_id, request.type, reply.duration, self.cancel, reply.plan)
        with self._changed:
            self._goals[goal.goal_id] = goal
            early = [s for s in self._early if s.goal_id == goal.goal_id]
        for status in early:
            goal._feed(status)
        if not asynchronous:
            goal.wait(timeout_s)
        return goal

    def submit(
        self, goal: dict, *, asynchronous: bool = True, timeout_s: float | None = None
    ) -> Goal:
        """Any goal as the contract's map (`{"type": ..., ...}`), e.g. one a CLI built."""
        return self._goal(dict(goal), asynchronous, timeout_s)

    def move_joint(
        self,
        joints,
        *,
        speed_scale: float = 1.0,
        asynchronous: bool = False,
        timeout_s: float | None = None,
    ) -> Goal:
        return self._goal(
            {
                "type": "joint",
                "joints": _floats(joints, "joints", (6,)).tolist(),
                "speed_scale": speed_scale,
            },
            asynchronous,
            timeout_s,
        )

    def move_linear(
        self,
        position,
        orientation=None,
        *,
        speed_scale: float = 1.0,
        asynchronous: bool = False,
        timeout_s: float | None = None,
    ) -> Goal:
        fields = {
            "type": "linear",
            "position": _floats(position, "position", (3,)).tolist(),
            "speed_scale": speed_scale,
        }
        if orientation is not None:
            fields["orientation"] = _floats(orientation, "orientation", (4,)).tolist()
        return self._goal(fields, asynchronous, timeout_s)

    def reorient(
        self,
        orientation,
        *,
        speed_scale: float = 1.0,
        asynchronous: bool = False,
        timeout_s: float | None = None,
    ) -> Goal:
        return self._goal(
            {
                "type": "reorient",
                "orientation": _floats(orientation, "orientation", (4,)).tolist(),
                "speed_scale": speed_scale,
            },
            asynchronous,
            timeout_s,
        )

    def duck(
        self,
        under_height: float,
        travel: float,
        *,
        speed_scale: float = 1.0,
        asynchronous: bool = False,
        timeout_s: float | None = None,
    ) -> Goal:
        return self._goal(
            {
                "type": "duck",
                "under_height": under_height,
                "travel": travel,
                "speed_scale": speed_scale,
            },
            asynchronous,
            timeout_s,
        )

    def reach(
        self,
        position,
        orientation=None,
        *,
        pitch: float | None = None,
        roll: float | None = None,
        approach: float = 0.0,
        speed_scale: float = 1.0,
        asynchronous: bool = False,
        timeout_s: float | None = None,
    ) -> Goal:
        """A target pose (frame A, m): a full `orientation` [x, y, z, w], or the paper's `pitch`
        (rad, yaw free) [+ `roll`]; `approach` m of final straight approach along the tool's z
        axis. The stack picks the IK solution and a collision-free route (ducking under
        obstacles by the split); `Goal.plan` says what it chose. No route: GoalRefused with
        reason `no_path`."""
        fields: dict = {
            "type": "reach",
            "position": _floats(position, "position", (3,)).tolist(),
            "approach": approach,
            "speed_scale": speed_scale,
        }
        if orientation is not None:
            fields["orientation"] = _floats(orientation, "orientation", (4,)).tolist()
        for name, value in (("pitch", pitch), ("roll", roll)):
            if value is not None:
                fields[name] = value
        return self._goal(fields, asynchronous, timeout_s)

    def hold_pose(self, *, speed_scale: float = 1.0) -> Goal:
        """Open-ended: returns at once; cancel the goal (or `stop()`) to end it."""
        return self._goal({"type": "hold_pose", "speed_scale": speed_scale}, True, None)

    def stop(self, *, asynchronous: bool = False, timeout_s: float | None = None) -> Goal:
        return self._goal({"type": "stop"}, asynchronous, timeout_s)

    def cancel(self, goal_id: str | None = None) -> MotionCancelReply:
        request = _argument(lambda: MotionCancel(goal_id=goal_id))
        return MotionCancelReply.from_dict(self._query(self.keys.motion_cancel, request.to_dict()))

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = MotionStatus.from_bytes(sample.payload.to_bytes())
        except MessageError:
            return
        with self._changed:
            goal = self._goals.get(status.goal_id)
            if goal is None:
                self._early.append(status)
        if goal is not None:
            goal._feed(status)
            if goal.done:
                with self._changed:
                    self._goals.pop(goal.goal_id, None)
