"""The goal book: the active goal, the last finished ones (for cancel replies) and the statuses
to publish on arm/motion/status. Pure: the executor passes the time and, with every status,
the motion's progress and hold time left.
"""

from __future__ import annotations

import uuid
from collections import OrderedDict
from dataclasses import dataclass

from common.errors import MessageError
from common.messages import MotionCancelReply, MotionStatus

HISTORY = 100  # finished goals remembered for cancel replies


@dataclass
class Goal:
    goal_id: str
    type: str
    state: str = "active"
    reason: str = ""
    ended_ns: int | None = None  # when the commanded motion ended (settling from then)
    last_status_ns: int = 0


def new_goal_id() -> str:
    return uuid.uuid4().hex[:12]


class GoalBook:
    def __init__(self) -> None:
        self.goal: Goal | None = None  # the newest accepted goal, active or not
        self.history: OrderedDict[str, str] = OrderedDict()
        self.statuses: list[MotionStatus] = []

    @property
    def active(self) -> Goal | None:
        goal = self.goal
        return goal if goal is not None and goal.state == "active" else None

    def replace(self, goal: Goal, now_ns: int, progress: float, time_left_s: float | None) -> None:
        """`goal` becomes the active one; the one it replaces is cancelled (with the progress
        and time left of its motion)."""
        if self.active is not None:
            reason = f"preempted by {goal.type} goal {goal.goal_id}"
            self.finish(self.active, "cancelled", reason, now_ns, progress, time_left_s)
        self.goal = goal

    def finish(
        self,
        goal: Goal,
        state: str,
        reason: str,
        now_ns: int,
        progress: float,
        time_left_s: float | None,
    ) -> None:
        goal.state, goal.reason = state, reason
        self.history[goal.goal_id] = state
        while len(self.history) > HISTORY:
            self.history.popitem(last=False)
        self.status(goal, now_ns, 1.0 if state == "succeeded" else progress, time_left_s)

    def status(self, goal: Goal, now_ns: int, progress: float, time_left_s: float | None) -> None:
        goal.last_status_ns = now_ns
        self.statuses.append(
            MotionStatus(
                stamp_ns=now_ns,
                goal_id=goal.goal_id,
                type=goal.type,
                state=goal.state,
                progress=progress,
                reason=goal.reason,
                hold_time_left_s=time_left_s,
            )
        )

    def to_cancel(self, goal_id: str | None) -> Goal | MotionCancelReply:
        """The active goal a cancel of `goal_id` (None: whichever is active) stops, or the reply
        when there is none to stop; MessageError for a goal never seen (or long forgotten)."""
        active = self.active
        if goal_id is None:
            return active if active is not None else MotionCancelReply(goal_id="", state="idle")
        if active is not None and goal_id == active.goal_id:
            return active
        if goal_id in self.history:
            return MotionCancelReply(goal_id=goal_id, state=self.history[goal_id])
        raise MessageError(
            "goal_id", f"no goal {goal_id!r} (neither active nor among the last {HISTORY})"
        )

    def drain(self) -> list[MotionStatus]:
        out, self.statuses = self.statuses, []
        return out
