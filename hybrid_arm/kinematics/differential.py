"""The arm's differential kinematics: the tool's geometric Jacobian and manipulability.

Pure numpy. The carriages' columns come from the linkage's lift (C rises as the split narrows),
the four serial joints' from their axes in the FK frames.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the kinematics class calls in here; no import cycle at run time
    from hybrid_arm.kinematics.core import ArmKinematics


def jacobian(kin: ArmKinematics, joints: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (N, 6, 6) of the tool: rows [v of P; omega], joints in order."""
    q = np.atleast_2d(np.asarray(joints, dtype=float))
    frames = kin.frames(q)
    p_end = frames[-1][:, :3, 3]
    jac = np.zeros((len(q), 6, 6))
    m = kin.model
    half = (q[:, 1] - q[:, 0] - m.e2_m) / 2
    lift = np.sqrt(m.d1_m**2 - half**2)
    jac[:, 0, 0] = jac[:, 0, 1] = 0.5
    jac[:, 2, 0] = half / (2 * lift)  # slider1 forward narrows the split: C rises
    jac[:, 2, 1] = -half / (2 * lift)
    for k in range(4):
        t = frames[k + 1]
        axis, origin = t[:, :3, 2], t[:, :3, 3]
        jac[:, :3, 2 + k] = np.cross(axis, p_end - origin)
        jac[:, 3:, 2 + k] = axis
    return jac


def manipulability(kin: ArmKinematics, joints: np.ndarray) -> np.ndarray:
    """Yoshikawa's measure sqrt(det(J J^T)) = |det J| (N,); 0 at a singularity.

    The Jacobian mixes m and rad, so compare values of this arm only, not across arms.
    """
    return np.abs(np.linalg.det(jacobian(kin, joints)))
