"""Cubic Hermite interpolation: the one implementation. Pure.

Used by the trajectory's motions (a Cartesian move's IK table, sampled between its cycles) and
by the bridge's setpoint buffer (between two time-stamped setpoints). Both know positions and
velocities at the ends of an interval; the cubic through them is unique, reproduces the ends
and their slopes exactly (the weights are exactly 0 and 1 there) and any cubic exactly.
"""

from __future__ import annotations

import numpy as np


def hermite(p0, v0, p1, v1, interval_s: float, s):
    """The cubic through (p0, v0) at s = 0 and (p1, v1) at s = 1, over `interval_s` seconds:
    (position, velocity) at s. Positions and velocities are scalars or arrays (per joint);
    velocities are per second, so the tangents are them times the interval."""
    s2, s3 = s * s, s * s * s
    position = (
        (2 * s3 - 3 * s2 + 1) * p0
        + (s3 - 2 * s2 + s) * interval_s * v0
        + (3 * s2 - 2 * s3) * p1
        + (s3 - s2) * interval_s * v1
    )
    velocity = (
        (6 * s2 - 6 * s) * (p0 - p1) / interval_s
        + (3 * s2 - 4 * s + 1) * v0
        + (3 * s2 - 2 * s) * v1
    )
    return position, velocity


def hermite_uniform(
    period_s: float, positions: np.ndarray, velocities: np.ndarray, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """(position, velocity) at t >= 0 s in a table sampled every `period_s` from t = 0
    (`positions`, `velocities`: (N, joints), N >= 2); past the last interval the last cubic
    goes on (the caller ends its motion there)."""
    i = min(int(t / period_s), len(positions) - 2)
    s = t / period_s - i
    return hermite(positions[i], velocities[i], positions[i + 1], velocities[i + 1], period_s, s)
