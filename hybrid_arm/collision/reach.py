"""The `reach` planner (issue 16 item 4): a target pose to a collision-free route, pure numpy.

plan_reach(current, target, world, kinematics=, checker=, limits=) returns a ReachPlan (legs
for the trajectory to stream, the solution chosen, whether it ducked, the smallest clearance)
or a NoPath with the reason (unreachable, blocked, approach_collides) and a message naming what
and where. No I/O, no clock. How it chooses (docs/world.md, "The reach planner"):

1. The IK solutions of the target: the full-pose ones (position + orientation), or the paper's
   family along the rail (position + pitch [+ roll]: slider1 traded against the planar arm).
2. For each, the pre-approach pose `approach_m` back along the tool's z axis on the same IK
   branch, and the final straight approach to the target (a LinearLeg).
3. Routes from the current pose to the pre-approach pose: straight; or through two waypoints
   at another split and a stowed wrist (lower in place, travel, rise on the far side; over at
   full height; around with the arm turned aside), ranked by an estimated duration.
4. The cheapest candidate whose legs are certified (hybrid_arm.collision.certify) wins.
"""

from __future__ import annotations

from hybrid_arm.collision.certify import LegCertifier
from hybrid_arm.collision.checker import ArmChecker, as_arrays
from hybrid_arm.collision.reach_search import search
from hybrid_arm.collision.reach_targets import solutions
from hybrid_arm.collision.reach_types import (
    REASONS,
    JointLeg,
    LinearLeg,
    NoPath,
    ReachLimits,
    ReachPlan,
    ReachTarget,
    as_vector,
)
from hybrid_arm.kinematics.core import ArmKinematics

__all__ = [
    "REASONS",
    "JointLeg",
    "LinearLeg",
    "NoPath",
    "ReachLimits",
    "ReachPlan",
    "ReachTarget",
    "plan_reach",
]


def plan_reach(
    current_joints,
    target: ReachTarget,
    world,
    *,
    kinematics: ArmKinematics,
    checker: ArmChecker,
    limits=None,
    base_x_m: float = 0.0,
) -> ReachPlan | NoPath:
    """The cheapest certified route from `current_joints` to the target, or why there is none.
    `world`: a World (at base displacement base_x_m), obstacles in frame A, or ObstacleArrays."""
    q0 = as_vector("current_joints", current_joints, 6)
    lim = ReachLimits.of(limits, kinematics.model)
    found = solutions(kinematics, target, q0, lim)
    if isinstance(found, str):
        return NoPath("unreachable", found)
    cert = LegCertifier(checker, as_arrays(world, base_x_m))
    return search(kinematics, cert, q0, target, found, lim)
