"""The human units of armctl's command lines (mm and degrees) to the contract's SI."""

from __future__ import annotations

import math


def joints_from_human(values) -> list[float]:
    """slider1 slider2 [mm] joint1..4 [deg] -> SI (m, rad)."""
    return [values[0] / 1000, values[1] / 1000] + [math.radians(v) for v in values[2:]]


def quat_from_rpy_deg(rpy) -> list[float]:
    """A fixed-axis roll, pitch, yaw in degrees as a unit quaternion [x, y, z, w]."""
    from hybrid_arm.kinematics.rotations import matrix_to_quat, rpy_to_matrix

    r, p, y = (math.radians(v) for v in rpy)
    return matrix_to_quat(rpy_to_matrix(r, p, y)).tolist()


def unit_quat(values) -> list[float]:
    """`--quat X Y Z W` normalized; ArmError for the zero quaternion (it has no direction)."""
    import numpy as np

    from common.errors import ArmError

    q = np.array(values, dtype=float)
    if not np.linalg.norm(q) > 0:
        raise ArmError("--quat: expected a non-zero quaternion")
    return (q / np.linalg.norm(q)).tolist()
