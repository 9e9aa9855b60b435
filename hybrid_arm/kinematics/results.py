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

    joints: np.ndarray  # (M, 6)
    pose_index: np.ndarray  # (M,) int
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
        return self.joints[b[i] : b[i + 1]]


def reason_codes(owner, geo, limits_ok, valid, limited_out, n: int) -> np.ndarray:
    """(N,) int8 codes into REASONS: why each pose kept no candidate, the first filter that
    emptied it (no geometric solution, then the joint limits, then the carriages)."""
    n_geo = np.bincount(owner[geo], minlength=n) + np.bincount(limited_out, minlength=n)
    n_lim = np.bincount(owner[limits_ok], minlength=n)
    n_valid = np.bincount(owner[valid], minlength=n)
    return np.where(n_valid > 0, 0, np.where(n_geo == 0, 1, np.where(n_lim == 0, 2, 3))).astype(
        np.int8
    )


def ranked(qt: np.ndarray, owner: np.ndarray, n: int, seed, max_solutions):
    """Candidates (6, M) grouped by pose in input order, nearest the seed first, capped."""
    if seed is not None:
        seeds = np.broadcast_to(np.asarray(seed, dtype=float), (n, 6))
        dist = np.linalg.norm(qt.T - seeds[owner], axis=1)
        dist = np.where(np.isnan(dist), 0.0, dist)  # a NaN seed row means "no seed"
        order = np.lexsort((dist, owner))
    elif len(owner) > 1 and np.any(owner[1:] < owner[:-1]):
        order = np.argsort(owner, kind="stable")
    else:
        order = None
    if order is not None:
        qt, owner = qt[:, order], owner[order]
    if max_solutions is not None:
        cap = np.broadcast_to(np.asarray(max_solutions), (n,))
        first = np.searchsorted(owner, np.arange(n))
        keep = np.arange(len(owner)) - first[owner] < cap[owner]
        qt, owner = qt[:, keep], owner[keep]
    return qt, owner
