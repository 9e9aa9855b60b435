"""Goals planned off the stream's lock (issue 19.3): prepare (under the lock, cheap), plan
(without it: the long part, IK at every cycle of a Cartesian path), commit (under the lock:
taken only if nothing changed meanwhile, else prepared again). Pure, like the executor.

What a goal starts from:
- the arm at rest: the plan holds whenever it is committed (it starts a lead after that);
- an offline motion (known in advance): the plan starts `handover` ahead of the last
  setpoint, from where that motion will be then; the motion runs on until then (a Window);
  a commit after the stream passed that time is stale;
- an online motion (a jog, a hold; not known in advance): the plan starts from where a stop
  begun at the prepare would end; at the commit a checked S-curve brings the arm there.
A plan checked against a world that a newer arm/world/state replaced before its commit is
stale too (prepared and planned again, against the newer one).
Cheap goal types (joint, hold_pose, stop: vectorized checks, no IK) are planned whole at the
commit, under the lock, from the state then; but a joint goal once a world was received is
planned here too (`off_owner`): its check against the world and the arm itself takes tens of
milliseconds, more than the stream's lead allows on the owner. From an offline motion it goes
on from that motion's state at the handover, continuously, as `submit` plans it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from common.messages import MotionGoal, MotionGoalReply
from services.trajectory.motions import JointMotion, Motion, SequenceMotion, Window
from services.trajectory.planner import Refused
from services.trajectory.profiles import Limits, State

if TYPE_CHECKING:
    from services.trajectory.executor import Commanded
    from services.trajectory.planner import Planner

log = logging.getLogger("trajectory")
EXPENSIVE = ("linear", "reorient", "duck", "reach")


@dataclass
class Ticket:
    goal: MotionGoal
    generation: int  # the executor's motion generation at the prepare
    cancels: int  # cancels seen when the goal arrived: a later one voids it
    start: State | None = None  # what the plan starts from (None: a cheap goal, planned at commit)
    handover_ns: int | None = None  # an offline motion: the setpoint time the plan takes over
    online: bool = False


@dataclass
class Planned:
    stop: JointMotion | None  # from a moving start: the stop before the rest part
    part: Motion | None
    refused: MotionGoalReply | None = None
    world: object = None  # the world it was checked against: a newer one at the commit is stale


class HandoverMixin:
    """Executor methods for planning off the stream's owner; see the module's doc."""

    if TYPE_CHECKING:  # what the Executor provides
        generation: int
        cancels: int
        motion_t0_ns: int
        lead_ns: int
        last: Commanded | None
        planner: Planner
        limits: Limits

        @property
        def motion(self) -> Motion | None: ...
        def _check_ready(self, now_ns: int) -> None: ...
        def _start_state(self, now_ns: int) -> tuple[State, int]: ...
        def _rest_plan(self, goal: MotionGoal, rest: np.ndarray) -> Motion: ...
        def _plan(self, goal: MotionGoal, start: State) -> Motion: ...
        def submit(self, goal: MotionGoal, now_ns: int) -> MotionGoalReply: ...
        def _accept(
            self, goal_type: str, motion: Motion, t0_ns: int, now_ns: int
        ) -> MotionGoalReply: ...

    def off_owner(self, goal: MotionGoal) -> bool:
        """Whether the goal is planned on the planner's thread: the types with IK along the
        path, and a joint goal once a world was received (its world check is long)."""
        return goal.type in EXPENSIVE or (goal.type == "joint" and self.planner.world is not None)

    def prepare(self, goal: MotionGoal, now_ns: int, handover_ns: int, cancels: int) -> Ticket:
        if not self.off_owner(goal):
            return Ticket(goal, self.generation, cancels)
        self._check_ready(now_ns)
        if self.motion is None or self.last is None:
            return Ticket(goal, self.generation, cancels, self._start_state(now_ns)[0])
        if self.motion.duration is not None:
            t_h = self.last.stamp_ns + handover_ns
            start = self.motion.state_at((t_h - self.motion_t0_ns) / 1e9)
            return Ticket(goal, self.generation, cancels, start, handover_ns=t_h)
        return Ticket(goal, self.generation, cancels, self.last.state, online=True)

    def plan_ticket(self, ticket: Ticket) -> Planned:
        """The long part, without the lock: reads only the planner (and the ticket)."""
        if ticket.start is None:
            return Planned(None, None)
        start, goal = ticket.start, ticket.goal
        world = self.planner.world  # read first: a newer one while planning makes it stale
        try:
            if goal.type == "joint" and not ticket.online:  # on from the handover, as submit
                return Planned(None, self._plan(goal, start), world=world)
            moving = bool(np.any(start.velocity) or np.any(start.acceleration))
            stop = self.planner.stop(start) if moving else None
            rest = start.position if stop is None else stop.end_position
            return Planned(stop, self._rest_plan(goal, rest), world=world)
        except Refused as exc:
            log.info("refused a %s goal: %s", goal.type, exc)
            return Planned(
                None,
                None,
                MotionGoalReply(goal_id="", duration=None, reason=exc.reason, message=exc.message),
            )

    def commit(self, ticket: Ticket, planned: Planned, now_ns: int) -> MotionGoalReply | None:
        """Take the planned goal now; None when the ticket is stale (prepare again)."""
        if ticket.cancels != self.cancels:
            return MotionGoalReply(
                goal_id="",
                duration=None,
                reason="cancelled",
                message="a cancel or a stop came after this goal, before it was planned",
            )
        if ticket.start is None:
            return self.submit(ticket.goal, now_ns)
        if planned.refused is not None:
            return planned.refused
        if ticket.generation != self.generation or planned.world is not self.planner.world:
            return None
        self._check_ready(now_ns)
        kind, part = ticket.goal.type, planned.part
        assert part is not None  # planned (not refused) from a start
        if ticket.handover_ns is None and not ticket.online:  # from rest
            return self._accept(kind, part, now_ns + self.lead_ns, now_ns)
        assert self.motion is not None  # the same generation as at the prepare: moving
        if not ticket.online:
            assert ticket.handover_ns is not None
            if self.last is None or self.last.stamp_ns >= ticket.handover_ns:
                return None
            offset = (self.last.stamp_ns - self.motion_t0_ns) / 1e9
            window = Window(self.motion, offset, (ticket.handover_ns - self.last.stamp_ns) / 1e9)
            parts = [p for p in (window, planned.stop, part) if p is not None]
            return self._accept(kind, SequenceMotion(parts), self.last.stamp_ns, now_ns)
        assert self.last is not None
        target = ticket.start.position if planned.stop is None else planned.stop.end_position
        try:
            approach = self.planner.checked_joint_motion(
                self.last.state, target, self.limits, "the way to its start"
            )
        except Refused as exc:
            return MotionGoalReply(
                goal_id="", duration=None, reason=exc.reason, message=exc.message
            )
        return self._accept(kind, SequenceMotion([approach, part]), self.last.stamp_ns, now_ns)
