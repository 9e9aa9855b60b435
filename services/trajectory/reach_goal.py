"""The `reach` goal (issue 16 item 4): a target pose, the reach planner's route to it
(`hybrid_arm.collision.reach.plan_reach`: the IK solution, a straight route or one that ducks
under an obstacle by the split, a final straight approach), streamed as a chained motion.
Pure, like the planner.

The route's joint legs are rest-to-rest ruckig S-curves with phase synchronization, one per
leg (no intermediate waypoints: ruckig's community version sends those to a cloud service),
so each streams the straight joint-space line the reach planner checked; its linear legs are
the planner's Cartesian paths (IK at every cycle). Every leg is checked again as it streams
(limits, carriage constraints, the world: `Planner.checked_joint_motion`, `Planner.linear`),
so a disagreement with the reach planner is a `collision` refusal, never a collision.
`NoPath` is refused with `no_path`, its reason (unreachable, blocked, approach_collides)
and message.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from common.messages import MotionGoal, ReachPlanInfo
from hybrid_arm.collision.reach import JointLeg, NoPath, ReachTarget, plan_reach
from hybrid_arm.collision.world import World
from services.trajectory.motions import Motion, SequenceMotion, Window
from services.trajectory.planner import Refused
from services.trajectory.profiles import State

if TYPE_CHECKING:
    from services.trajectory.planner import Planner

REACH = "reach"


class ReachMotion(SequenceMotion):
    """The legs one after another, and what the reach planner chose (for the reply)."""

    def __init__(self, parts, solution: np.ndarray, ducked: bool, clearance_m: float | None):
        super().__init__(parts)
        self.solution, self.ducked, self.clearance_m = solution, ducked, clearance_m


def reach_target(goal: MotionGoal) -> ReachTarget:
    return ReachTarget(
        position_m=np.array(goal.position, dtype=float),
        orientation=None if goal.orientation is None else np.array(goal.orientation, float),
        pitch_rad=goal.pitch,
        roll_rad=goal.roll,
        approach_m=goal.approach or 0.0,
    )


def plan_reach_motion(planner: Planner, rest: np.ndarray, goal: MotionGoal) -> ReachMotion:
    """The route from rest at `rest`, each leg checked as it will stream; Refused otherwise."""
    limits = planner.limits.scaled(goal.speed_scale)
    world = planner.world if planner.world is not None else World()
    found = plan_reach(
        rest,
        reach_target(goal),
        world,
        kinematics=planner.kin,
        checker=planner.checker,
        limits=limits,
        base_x_m=planner.base_x_m,
    )
    if isinstance(found, NoPath):
        raise Refused("no_path", f"{REACH}: {found.reason}: {found.message}")
    parts: list[Motion] = []
    q = np.asarray(rest, dtype=float)
    for i, leg in enumerate(found.legs):
        what = f"{REACH}: leg {i + 1} ({leg.purpose})"
        if isinstance(leg, JointLeg):
            target = planner.joint_target(leg.joints)
            part: Motion = planner.checked_joint_motion(State.at_rest(q), target, limits, what)
        else:
            try:
                part = planner.linear(q, leg.position_m, leg.orientation, goal.speed_scale)
            except Refused as exc:
                raise Refused(exc.reason, f"{what}: {exc.message}") from None
        end = part.end_position
        assert end is not None  # offline legs end at rest
        q = np.asarray(end, dtype=float)
        parts.append(part)
    clearance = float(found.clearance_m) if math.isfinite(found.clearance_m) else None
    return ReachMotion(parts, q, bool(found.ducked), clearance)


def _find_reach(motion: Motion) -> ReachMotion | None:
    if isinstance(motion, ReachMotion):
        return motion
    if isinstance(motion, Window):
        return None  # the motion a reach preempts
    if isinstance(motion, SequenceMotion):
        return next((r for r in map(_find_reach, motion.parts) if r is not None), None)
    return None


def reach_info(motion: Motion) -> ReachPlanInfo | None:
    """The reply's `plan` for an accepted reach goal (None for every other goal): the duration
    is the goal's, from its acceptance (with a stop or a handover before the route)."""
    reach = _find_reach(motion)
    if reach is None:
        return None
    return ReachPlanInfo(
        solution=tuple(float(v) for v in reach.solution),
        ducked=reach.ducked,
        clearance=reach.clearance_m,
        duration=float(motion.duration or 0.0),
    )
