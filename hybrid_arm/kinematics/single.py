"""One full pose, solved with `math` on Python floats: the same closed form as
`ArmKinematics._wrist_branches` + `_finish`, for the single-pose `arm/ik` query, where numpy's
per-call overhead (~100 calls, ~150 us) would dominate the reply time.

tests/test_ik_single.py checks that it returns the same solutions, in the same order, with
the same reasons as the vectorized core.
"""

from __future__ import annotations

import math

from common.config import ArmModel
from hybrid_arm.kinematics.results import EDGE_TOL, REASONS, SINGULAR_SIN3

_TWO_PI = 2 * math.pi


def _wrap_once(a: float) -> float:
    return a - _TWO_PI if a > math.pi else a + _TWO_PI if a <= -math.pi else a


def solve_full_pose(model: ArmModel, lower, upper, position, quat, seed=None, max_solutions=None):
    """(solutions, reason) for a full pose, or None when the approach axis is vertical (the
    redundant case, left to the vectorized core)."""
    m = model
    px, py, pz = position
    x, y, z, w = quat
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    ax, ay, az = 2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)  # approach
    tx, ty, tz = 1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)  # tool x
    horiz = math.hypot(ax, ay)
    if horiz < SINGULAR_SIN3:
        return None
    lo = [v - EDGE_TOL for v in lower]
    hi = [v + EDGE_TOL for v in upper]
    min_spacing = m.min_carriage_spacing_m - EDGE_TOL
    max_spacing = m.max_carriage_spacing_m + EDGE_TOL
    found, n_geo, n_lim = [], 0, 0
    c3 = -az
    for t in (1.0, -1.0):
        s3, cos_phi, sin_phi = t * horiz, t * ax / horiz, t * ay / horiz
        theta3 = math.atan2(s3, c3)
        phi = math.atan2(sin_phi, cos_phi)
        along = cos_phi * tx + sin_phi * ty
        theta4 = math.atan2(sin_phi * tx - cos_phi * ty, c3 * along + s3 * tz)
        rho = m.d3_m + m.d4_m * s3
        u = (py - rho * sin_phi - m.e4_m) / m.d2_m
        lift = pz + m.d4_m * c3 - m.h_m - m.e1_m
        if abs(u) > 1.0 + EDGE_TOL or not 0 < lift <= m.d1_m + EDGE_TOL:
            continue
        u = min(max(u, -1.0), 1.0)
        cos1 = math.sqrt(1.0 - u * u)
        half_span = m.e2_m / 2 + math.sqrt(max(m.d1_m**2 - lift * lift, 0.0))
        mid0 = px - rho * cos_phi - m.e3_m
        for elbow in (1.0, -1.0):
            theta1 = math.atan2(u, elbow * cos1)
            mid = mid0 - elbow * m.d2_m * cos1
            q = (mid - half_span, mid + half_span, theta1, _wrap_once(phi - theta1), theta3, theta4)
            n_geo += 1
            if not all(a <= v <= b for v, a, b in zip(q, lo, hi)):
                continue
            n_lim += 1
            if min_spacing <= q[1] - q[0] <= max_spacing:
                found.append([min(max(v, a), b) for v, a, b in zip(q, lower, upper)])
    if seed is not None:
        found.sort(key=lambda q: math.dist(q, seed))
    if max_solutions is not None:
        found = found[:max_solutions]
    code = 0 if found else 1 if n_geo == 0 else 2 if n_lim == 0 else 3
    return found, REASONS[code]
