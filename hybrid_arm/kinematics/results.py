"""What an IK batch returns: the solutions grouped by pose, and why a pose has none.

Pure numpy, no I/O; the reason codes are the contract's (`reason` in `arm/ik` replies).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REASON_OK = ""
REASON_UNREACHABLE = "unreachable"
REASON_JOINT_LIMITS = "joint_limits"
REASON_CARRIAGE = "carriage_constraints"
REASONS = (REASON_OK, REASON_UNREACHABLE, REASON_JOINT_LIMITS, REASON_CARRIAGE)

#: |sin theta3| below this makes the full-pose IK redundant (approach axis vertical).
SINGULAR_SIN3 = 1e-9
#: Slack for rounding at the edge of a domain (|cos| <= 1, limits); solutions are clipped.
EDGE_TOL = 1e-9

@dataclass(frozen=True)
class IKResult:
    """Solutions of a batch of poses.

    `joints[k]` solves pose `pose_index[k]`; rows are grouped by pose in input order and,
    within a pose, best first. `reasons[i]` is "" when pose i has solutions, otherwise why not.
    """

    joints: np.ndarray        # (M, 6)
    pose_index: np.ndarray    # (M,) int
    reason_codes: np.ndarray  # (N,) int8, index into REASONS

    @property
    def reasons(self) -> np.ndarray:
        """(N,) str: "" or why pose i has no solution."""
        return np.array(REASONS)[self.reason_codes]

    @property
    def n_poses(self) -> int:
        return len(self.reason_codes)

    def bounds(self) -> np.ndarray:
        """(N + 1,) offsets: pose i's rows are joints[bounds[i]:bounds[i+1]]."""
        return np.searchsorted(self.pose_index, np.arange(self.n_poses + 1))

    def for_pose(self, i: int) -> np.ndarray:
        b = self.bounds()
        return self.joints[b[i]:b[i + 1]]
