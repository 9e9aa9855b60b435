"""The reach planner's candidates: the target's IK solutions and each one's final approach.

Pure numpy. A full pose has up to four solutions (two wrist branches times two elbows); the
paper's position + pitch form has a family along the rail (slider1 on the 1 mm grid, both
elbows, both wrist branches), and so has a full pose whose approach axis is vertical. With the
roll free (pitch form, roll None) joint4 stays where it is: it turns the tool about its own
axis, which moves neither the end point nor any capsule.

The approach: the pre-approach pose is `approach_m` back along the tool's z axis with the same
orientation, on the same IK branch as the solution; the end point then runs the straight line
to the target (a LinearLeg, which the trajectory follows on that branch). With the approach
axis vertical the branch is the redundant one: there the approach is the straight joint line
that only changes the split (the midpoint and joints 1-4 stay, so the end point moves along
the vertical line exactly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid_arm.kinematics.core import ArmKinematics
from hybrid_arm.kinematics.results import SINGULAR_SIN3
from hybrid_arm.kinematics.rotations import matrix_to_quat, quat_to_matrix

APPROACH_STEP_M = 0.005  # the linear approach is sampled every 5 mm (and refined if needed)


@dataclass(frozen=True)
class Solutions:
    """The target's IK solutions (M, 6), legal (joint limits, carriages)."""

    joints: np.ndarray
    family: bool  # the paper's family along the rail (or a vertical full pose)


@dataclass(frozen=True)
class Approach:
    """A candidate's final approach: pre-approach joints, and how the leg runs."""

    solution: np.ndarray  # (6,) at the target
    pre: np.ndarray  # (6,) at the pre-approach pose
    linear: bool  # a LinearLeg (else a straight joint line, the vertical case, or none)
    position_m: np.ndarray  # the target's end point
    orientation: np.ndarray  # (4,) the tool's orientation along the approach
    branch: int = -1  # the ik_branches branch the linear leg follows

    def q_of(self, kin: ArmKinematics, start_m: np.ndarray):
        """The approach as joints q(t), t in [0, 1] from the pre-approach pose to the target."""
        rot = quat_to_matrix(self.orientation)
        if not self.linear:
            return lambda t: self.pre + t[:, None] * (self.solution - self.pre)

        def q_of(t):
            pos = start_m + t[:, None] * (self.position_m - start_m)
            joints, valid = kin.ik_branches(pos, np.broadcast_to(rot, (len(t), 3, 3)))
            q = joints[:, self.branch]
            q[~valid[:, self.branch]] = np.nan
            return q

        return q_of


def solutions(kin: ArmKinematics, target, q0: np.ndarray, lim) -> Solutions | str:
    """Every legal IK solution of the target, or the message of why there is none."""
    p = target.position_m
    if target.orientation is not None:
        rot = quat_to_matrix(target.orientation)
        res = kin.ik_pose(p, rot, step=lim.ik_step_m)
        approach = rot[:, 2]
        family = bool(np.hypot(approach[0], approach[1]) < SINGULAR_SIN3)
    else:
        roll = 0.0 if target.roll_rad is None else target.roll_rad
        res = kin.ik_pitch(p, target.pitch_rad, roll, step=lim.ik_step_m)
        family = True
    q = np.array(res.joints, dtype=float)
    if target.orientation is None and target.roll_rad is None and len(q):
        q[:, 5] = np.clip(q0[5], kin.lower[5], kin.upper[5])
    if not len(q):
        reason = str(res.reasons[0]).replace("_", " ")
        where = np.round(p * 1000, 1).tolist()
        return f"the target {where} mm has no IK solution ({reason})"
    return Solutions(q, family)


def approach_of(kin: ArmKinematics, solution: np.ndarray, approach_m: float, lim) -> Approach | str:
    """The candidate's pre-approach pose and leg, or why its approach cannot be run."""
    pos, rot = kin.fk(solution)
    pos, rot = pos[0], rot[0]
    quat = matrix_to_quat(rot)
    if approach_m <= 0:
        return Approach(solution, solution, False, pos, quat)
    z = rot[:, 2]
    start = pos - approach_m * z
    if abs(np.sin(solution[4])) < max(lim.min_sin_joint3, 1e-6):
        return _vertical(kin, solution, start, pos, quat, approach_m * z[2])
    n = int(np.ceil(approach_m / APPROACH_STEP_M)) + 1
    u = np.linspace(0.0, 1.0, n)
    path = start + u[:, None] * (pos - start)
    joints, valid = kin.ik_branches(path, np.broadcast_to(rot, (n, 3, 3)))
    branch = int(np.argmin(np.nan_to_num(np.linalg.norm(joints[-1] - solution, axis=1), nan=9.0)))
    if np.linalg.norm(joints[-1, branch] - solution) > 1e-6:
        return "its IK branch cannot be followed along the approach"
    q = joints[:, branch]
    if not valid[:, branch].all():
        k = int(np.argmin(valid[:, branch]))
        return f"the approach leaves the workspace at {np.round(path[k] * 1000, 1).tolist()} mm"
    if (np.abs(np.sin(q[:, 4])) < lim.min_sin_joint3).any() or (
        np.abs(np.cos(q[:, 2])) < lim.min_cos_joint1
    ).any():
        return "the approach passes a wrist or elbow singularity"
    if (np.abs(np.diff(q, axis=0)) > 0.5).any():
        return "the approach's joints jump (a joint range ends on it)"
    return Approach(solution, q[0].copy(), True, pos, quat, branch)


def _vertical(kin, solution, start, pos, quat, dz) -> Approach | str:
    """The vertical approach: C moves up or down by the approach's drop, by the split."""
    m = kin.model
    cz = float(kin.platform(solution[0:1], solution[1:2])[0, 2]) - dz
    lift = cz - m.h_m - m.e1_m
    if not 0 < lift <= m.d1_m:
        return f"the pre-approach pose at {np.round(start * 1000, 1).tolist()} mm is out of reach"
    mid = (solution[0] + solution[1]) / 2
    half = m.e2_m / 2 + np.sqrt(m.d1_m**2 - lift**2)
    pre = solution.copy()
    pre[0], pre[1] = mid - half, mid + half
    if not kin.within_limits(pre)[0]:
        return "the pre-approach pose breaks a joint limit or a carriage constraint"
    return Approach(solution, pre, False, pos, quat)
