"""A goal handle: what `Arm.move_*` return. Statuses arrive on arm/motion/status and are routed
here by goal id; `wait` blocks until the goal ends, its timeout passes, or the trajectory
service goes away (GoalLost), never longer."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator

from common.messages import MotionCancelReply, MotionStatus, ReachPlanInfo
from hybrid_arm.client.errors import GoalLost

TERMINAL = ("succeeded", "aborted", "cancelled")


class Goal:
    """One accepted goal. `status` is the latest MotionStatus (None before the first),
    `done` is True once it is terminal; `duration` is the planned duration (None: open-ended);
    `plan` is what a reach goal's planner chose (ReachPlanInfo; None for other goals)."""

    def __init__(
        self,
        goal_id: str,
        goal_type: str,
        duration: float | None,
        cancel: Callable[[str], MotionCancelReply],
        plan: ReachPlanInfo | None = None,
    ):
        self.goal_id, self.type, self.duration = goal_id, goal_type, duration
        self.plan = plan
        self._cancel = cancel
        self._changed = threading.Condition()
        self._history: deque[MotionStatus] = deque(maxlen=1000)
        self._callbacks: list[Callable[[MotionStatus], None]] = []
        self.status: MotionStatus | None = None
        self.lost: str | None = None  # why the goal's end can no longer be known

    # ------------------------------------------------------------ fed by the Arm
    def _feed(self, status: MotionStatus) -> None:
        with self._changed:
            if self.done:
                return
            self.status = status
            self._history.append(status)
            callbacks = list(self._callbacks)
            self._changed.notify_all()
        for callback in callbacks:
            callback(status)

    def _lose(self, why: str) -> None:
        with self._changed:
            if not self.done:
                self.lost = why
            self._changed.notify_all()

    # ------------------------------------------------------------ for users
    @property
    def done(self) -> bool:
        return self.status is not None and self.status.state in TERMINAL

    @property
    def succeeded(self) -> bool:
        return self.done and self.status.state == "succeeded"

    def on_status(self, callback: Callable[[MotionStatus], None]) -> None:
        """Call `callback(status)` for every later status (in the client's receiving thread)."""
        with self._changed:
            self._callbacks.append(callback)

    def wait(self, timeout: float | None = None) -> MotionStatus:
        """The terminal status. Raises TimeoutError after `timeout` s (None: the planned duration
        + 10 s, or forever for an open-ended goal), GoalLost if the service went away."""
        if timeout is None and self.duration is not None:
            timeout = self.duration + 10.0
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            while not self.done:
                if self.lost is not None:
                    raise GoalLost(f"goal {self.goal_id}: {self.lost}")
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise TimeoutError(
                        f"goal {self.goal_id} not finished within {timeout:g} s "
                        f"(last state {self.status.state if self.status else 'none'})"
                    )
                self._changed.wait(left)
            return self.status

    def statuses(self, timeout: float | None = None) -> Iterator[MotionStatus]:
        """Every status from now until the goal ends (each wait bounded by `timeout`)."""
        seen = 0
        while True:
            with self._changed:
                deadline = None if timeout is None else time.monotonic() + timeout
                while len(self._history) <= seen and not self.done and self.lost is None:
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        raise TimeoutError(f"goal {self.goal_id}: no status within {timeout:g} s")
                    self._changed.wait(left)
                fresh = list(self._history)[seen:]
                seen += len(fresh)
                lost, done = self.lost, self.done
            yield from fresh
            if done:
                return
            if lost is not None:
                raise GoalLost(f"goal {self.goal_id}: {lost}")

    def cancel(self) -> MotionCancelReply:
        """A jerk-limited stop of this goal; returns the service's reply."""
        return self._cancel(self.goal_id)

    def __repr__(self) -> str:
        state = self.status.state if self.status else "pending"
        return f"Goal({self.goal_id!r}, {self.type}, {state})"
