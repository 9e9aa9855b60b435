"""Test moves: a minimum-jerk profile, the simplest smooth stream a test can send a bridge."""

from __future__ import annotations

import numpy as np


def minimum_jerk(
    start: np.ndarray, goal: np.ndarray, duration: float, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """(position, velocity) at `t` s of a minimum-jerk move from `start` to `goal` in `duration`
    s, at rest at both ends (clamped outside [0, duration])."""
    s = min(max(t / duration, 0.0), 1.0)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    return start + (goal - start) * shape, (goal - start) * rate
