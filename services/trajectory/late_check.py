"""A joint goal from rest streams its first setpoint before its late check (issue 18.1): the
cheap checks first, then the motion begins (the first tick streams its start, where the arm
already is) and the sampled check along its path runs after that setpoint went out. A refusal
then puts the motion before it back: the arm, still at its start, stays there. Pure, like the
executor; the service calls `start_goal`, ticks once, then `finish_goal`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.errors import NotReadyError
from common.messages import MotionGoal, MotionGoalReply
from services.trajectory.motions import JointMotion, Motion
from services.trajectory.planner import JOINT_GOAL, Refused
from services.trajectory.profiles import State

if TYPE_CHECKING:
    from services.trajectory.goals import GoalBook
    from services.trajectory.planner import Planner
    from services.trajectory.profiles import Limits

log = logging.getLogger("trajectory")


@dataclass(frozen=True)
class Provisional:
    """A joint goal from rest that streams before its late check (`Executor.start_goal`)."""

    goal: MotionGoal
    motion: JointMotion
    start: State
    t0_ns: int
    now_ns: int
    previous: tuple[Motion | None, int, int | None]  # motion, its t0, tail: what a refusal restores


class LateCheckMixin:
    """Executor methods for a goal that streams before its late check; see the module's doc."""

    if TYPE_CHECKING:  # what the Executor provides
        goals: GoalBook
        planner: Planner
        limits: Limits
        lead_ns: int
        motion: Motion | None
        motion_t0_ns: int
        tail_until_ns: int | None

        def _check_ready(self, now_ns: int) -> None: ...
        def _start_state(self, now_ns: int) -> tuple[State, int]: ...
        def _begin(self, motion: Motion, t0_ns: int) -> None: ...
        def submit(self, goal: MotionGoal, now_ns: int) -> MotionGoalReply: ...
        def _accept(
            self, goal_type: str, motion: Motion, t0_ns: int, now_ns: int
        ) -> MotionGoalReply: ...

    def start_goal(self, goal: MotionGoal, now_ns: int) -> MotionGoalReply | Provisional:
        """`submit`, except for a joint goal from rest with no goal active: its motion begins
        after the cheap checks (the first tick then streams its start, where the arm is) and
        `finish_goal` does the sampled one. Every goal is refused as `submit` refuses it."""
        if goal.type != "joint" or self.goals.active is not None:
            return self.submit(goal, now_ns)
        self._check_ready(now_ns)
        start, t0 = self._start_state(now_ns)
        if np.any(start.velocity) or np.any(start.acceleration):
            return self.submit(goal, now_ns)
        try:
            target = self.planner.joint_target(goal.joints)
            limits = self.limits.scaled(goal.speed_scale)
            profile = self.planner.joint_profile(start, target, limits, JOINT_GOAL)
        except Refused as exc:
            log.info("refused a %s goal: %s", goal.type, exc)
            return MotionGoalReply(
                goal_id="", duration=None, reason=exc.reason, message=exc.message
            )
        first = profile.at((now_ns + self.lead_ns - t0) / 1e9)  # what the first tick streams: the
        try:  # start, or a period in (after a tail)
            self.planner.check_joints(first.position[None], start.position, JOINT_GOAL)
        except Refused:
            return self.submit(goal, now_ns)  # checked whole first, as before
        if not profile.duration > 0:  # nothing to stream ahead of the check
            return self.submit(goal, now_ns)
        started = Provisional(
            goal,
            JointMotion(profile),
            start,
            t0,
            now_ns,
            (self.motion, self.motion_t0_ns, self.tail_until_ns),
        )
        self._begin(started.motion, t0)
        return started

    def finish_goal(self, started: Provisional) -> MotionGoalReply:
        """The late check of a started goal: accepted as at its start, or refused with what
        `submit` would have said; the arm, still at its start (only the first setpoint went
        out), then stays there (the motion before it is put back)."""
        if self.motion is not started.motion:
            raise NotReadyError(
                "arm/state/joints", "the stream stopped before the goal was checked"
            )
        try:
            self.planner.check_carriages_along(
                started.motion.profile, started.start.position, JOINT_GOAL
            )
        except Refused as exc:
            log.info("refused a %s goal: %s", started.goal.type, exc)
            self.motion, self.motion_t0_ns, self.tail_until_ns = started.previous
            return MotionGoalReply(
                goal_id="", duration=None, reason=exc.reason, message=exc.message
            )
        return self._accept(started.goal.type, started.motion, started.t0_ns, started.now_ns)
