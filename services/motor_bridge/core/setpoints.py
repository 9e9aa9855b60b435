"""Time-stamped setpoints -> the bridge cycle's target, and the stop when they run out. Pure.

`arm/cmd/joints` setpoints carry `stamp_ns`, the time the arm should be there. Each cycle
samples the buffer at its own time: cubic Hermite (common/interp.py, the one implementation)
between the two bracketing setpoints (positions and velocities), the first setpoint held while
the stream is still ahead, and `stale` with the age past the newest once it has run out; the
caller then stops with `JerkLimitedHold`.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.interp import hermite

OK, AHEAD, STALE = "ok", "ahead", "stale"


@dataclass(frozen=True)
class Sample:
    position: np.ndarray  # m or rad, joint order
    velocity: np.ndarray  # zero unless status is ok (a hold)
    status: str  # ok | ahead | stale
    stale_ns: int = 0  # how long now is past the newest setpoint (stale only)


class SetpointBuffer:
    """The newest `capacity` setpoints in stamp order. A push whose seq is not newer than the
    newest accepted, or whose stamp is not later, is dropped (late, duplicate or reordered)."""

    def __init__(self, capacity: int = 16, n_joints: int = 6):
        if capacity < 2:
            raise ValueError(f"capacity: need at least 2 setpoints to interpolate, got {capacity}")
        self.n_joints = n_joints
        self._stamps: deque[int] = deque(maxlen=capacity)
        self._points: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=capacity)
        self._seq: int | None = None

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_stamp_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    @property
    def newest_position(self) -> np.ndarray | None:
        return self._points[-1][0] if self._points else None

    def clear(self) -> None:
        """Forget everything, e.g. when a new trajectory process restarts seq."""
        self._stamps.clear()
        self._points.clear()
        self._seq = None

    def push(
        self, stamp_ns: int, seq: int, position: Sequence[float], velocity: Sequence[float]
    ) -> bool:
        """Add one setpoint; False when it was dropped as out of order or duplicate."""
        if self._seq is not None and (seq <= self._seq or stamp_ns <= self._stamps[-1]):
            return False
        p, v = np.array(position, dtype=float), np.array(velocity, dtype=float)
        if p.shape != (self.n_joints,) or v.shape != (self.n_joints,):
            raise ValueError(
                f"position, velocity: expected {self.n_joints} values each, got {p.shape}, "
                f"{v.shape}"
            )
        self._seq = seq
        self._stamps.append(int(stamp_ns))
        self._points.append((p, v))
        return True

    def sample(self, now_ns: int) -> Sample | None:
        """The target for `now_ns`; None before the first setpoint."""
        if not self._stamps:
            return None
        if now_ns < self._stamps[0]:
            p = self._points[0][0]
            return Sample(p.copy(), np.zeros_like(p), AHEAD)
        if now_ns > self._stamps[-1]:
            p = self._points[-1][0]
            return Sample(p.copy(), np.zeros_like(p), STALE, now_ns - self._stamps[-1])
        i = bisect.bisect_left(self._stamps, now_ns)
        if self._stamps[i] == now_ns:
            p, v = self._points[i]
            return Sample(p.copy(), v.copy(), OK)
        (p0, v0), (p1, v1) = self._points[i - 1], self._points[i]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        position, velocity = hermite(p0, v0, p1, v1, (t1 - t0) * 1e-9, (now_ns - t0) / (t1 - t0))
        return Sample(position, velocity, OK)


@dataclass(frozen=True)
class HoldState:
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    done: bool  # every joint stands still


def _stop_plan(v: float, a: float, a_max: float, j_max: float) -> tuple[tuple[float, float], ...]:
    """(jerk, duration) segments taking (v, a) to (0, 0), time-optimal within a_max, j_max.

    Mirrored so that the velocity left after ramping a to zero at once is >= 0: then jerk
    -J takes a down to -a_peak, a_peak is held, and jerk +J brings it back to zero.
    Velocity balance: v + a^2 / 2J - a_peak^2 / J - a_peak T = 0.
    """
    left = v + a * abs(a) / (2 * j_max)
    m = 1.0 if left > 0 or (left == 0 and a <= 0) else -1.0
    v, a = m * v, m * a
    reach = v + a * a / (2 * j_max)
    if reach >= a_max * a_max / j_max:
        peak, hold = a_max, (reach - a_max * a_max / j_max) / a_max
    else:
        peak, hold = math.sqrt(max(j_max * reach, 0.0)), 0.0
    return ((-m * j_max, max((a + peak) / j_max, 0.0)), (0.0, hold), (m * j_max, peak / j_max))


class JerkLimitedHold:
    """A jerk-limited stop of every joint from its current state to zero velocity (and zero
    acceleration), within per-joint max_acceleration and max_jerk; stepped by `dt`.
    An initial |acceleration| above max_acceleration (a noisy estimate) is clipped."""

    def __init__(
        self, current_position, current_velocity, current_acceleration, max_acceleration, max_jerk
    ):
        self._p0 = np.array(current_position, dtype=float)
        self._v0 = np.array(current_velocity, dtype=float)
        a_max, j_max = (
            np.broadcast_to(max_acceleration, self._p0.shape),
            np.broadcast_to(max_jerk, self._p0.shape),
        )
        if np.any(a_max <= 0) or np.any(j_max <= 0):
            raise ValueError("max_acceleration, max_jerk: must be > 0")
        self._a0 = np.clip(np.array(current_acceleration, dtype=float), -a_max, a_max)
        self._plans = [
            _stop_plan(v, a, am, jm) for v, a, am, jm in zip(self._v0, self._a0, a_max, j_max)
        ]
        self._ends = [sum(d for _, d in plan) for plan in self._plans]
        self.duration = max(self._ends, default=0.0)
        self.elapsed = 0.0

    def at(self, t: float) -> HoldState:
        """The state `t` seconds after the start (exact integration of the constant-jerk pieces)."""
        n = len(self._plans)
        p, v, a = np.empty(n), np.empty(n), np.empty(n)
        for k, plan in enumerate(self._plans):
            pk, vk, ak, left = self._p0[k], self._v0[k], self._a0[k], max(t, 0.0)
            for jerk, duration in plan:
                h = min(left, duration)
                pk += vk * h + ak * h * h / 2 + jerk * h**3 / 6
                vk += ak * h + jerk * h * h / 2
                ak += jerk * h
                left -= h
            if t >= self._ends[k]:
                vk, ak = 0.0, 0.0  # at or past the end: exactly still (no rounding drift)
            p[k], v[k], a[k] = pk, vk, ak
        return HoldState(p, v, a, done=bool(t >= self.duration))

    def step(self, dt: float) -> HoldState:
        self.elapsed += dt
        return self.at(self.elapsed)
