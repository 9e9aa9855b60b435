"""The paper's segmented PID for the carriages in CSV mode. Pure: time comes in as `dt`.

The distance to go |target - actual| picks a range (upper bounds `ranges`, config
`pid_ranges_m`), each with its own kp, ki, kd. The output is a velocity command:

    v = target_velocity + kp e + I - kd v_measured + B,      e = target - actual

- D acts on the measurement, never on e, so a target step gives no derivative kick.
- I integrates ki e dt (ki inside the sum, so a change of ki never steps the output); it is
  clamped to +-max_integral and frozen while the output saturates in the direction of e.
- B makes range switches bumpless: at a switch it takes the step the new gains would cause
  (so the output is continuous) and then fades with time constant `blend_s`. The integrator
  is not used for this: absorbing a P step of (kp_old - kp_new) * r there would leave an
  offset as large as the P term near the target, which only ki could remove (slowly, or
  never where ki = 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PidTerms:
    """The last update's parts, for logging and tests (m/s)."""

    range_index: int
    feed_forward: float
    p: float
    i: float
    d: float
    bump: float
    output: float
    saturated: bool


class SegmentedPid:
    def __init__(
        self,
        ranges: Sequence[float],
        kp: Sequence[float],
        ki: Sequence[float],
        kd: Sequence[float],
        max_velocity: float,
        max_integral: float | None = None,
        blend_s: float = 0.05,
    ):
        n = len(ranges)
        if n == 0 or not all(len(g) == n for g in (kp, ki, kd)):
            raise ValueError(
                f"ranges, kp, ki, kd: expected equal non-zero lengths, got "
                f"{len(ranges)}, {len(kp)}, {len(ki)}, {len(kd)}"
            )
        if ranges[0] <= 0 or any(b <= a for a, b in zip(ranges, ranges[1:])):
            raise ValueError(
                f"ranges: expected increasing positive upper bounds, got {list(ranges)}"
            )
        if min(*kp, *ki, *kd) < 0:
            raise ValueError("kp, ki, kd: gains must be >= 0")
        if not max_velocity > 0 or not blend_s > 0:
            raise ValueError("max_velocity, blend_s: must be > 0")
        self.ranges = tuple(float(r) for r in ranges)
        self.kp, self.ki, self.kd = (tuple(float(g) for g in gains) for gains in (kp, ki, kd))
        self.max_velocity = float(max_velocity)
        self.max_integral = float(max_velocity if max_integral is None else max_integral)
        self.blend_s = float(blend_s)
        self.reset()

    @classmethod
    def from_axis(cls, axis, max_velocity: float, **kwargs) -> SegmentedPid:
        """From an AxisConfig in CSV mode (pid_ranges, pid_kp, pid_ki, pid_kd)."""
        return cls(axis.pid_ranges, axis.pid_kp, axis.pid_ki, axis.pid_kd, max_velocity, **kwargs)

    def reset(self, integral: float = 0.0) -> None:
        """Forget the state (e.g. on enable); `integral` preloads I (m/s)."""
        self._integral = max(-self.max_integral, min(self.max_integral, float(integral)))
        self._bump = 0.0
        self._range: int | None = None
        self._previous_position: float | None = None
        self.last: PidTerms | None = None

    def range_for(self, distance: float) -> int:
        """The range holding |distance|; beyond the last bound, the last range."""
        d = abs(distance)
        for i, bound in enumerate(self.ranges):
            if d <= bound:
                return i
        return len(self.ranges) - 1

    def update(
        self,
        target_position: float,
        target_velocity: float,
        actual_position: float,
        actual_velocity: float | None,
        dt: float,
    ) -> float:
        """The velocity command (m/s). Without `actual_velocity` (TPDO2 not mapped) the
        measured velocity is the difference of the positions over `dt`."""
        if not dt > 0:
            raise ValueError(f"dt: must be > 0, got {dt}")
        if actual_velocity is None:
            prev = self._previous_position
            actual_velocity = 0.0 if prev is None else (actual_position - prev) / dt
        self._previous_position = actual_position
        error = target_position - actual_position
        k = self.range_for(error)
        self._bump *= math.exp(-dt / self.blend_s)
        if self._range is not None and k != self._range:
            # Bumpless: hand the step of the P and D terms over to B.
            j = self._range
            self._bump += (self.kp[j] - self.kp[k]) * error - (
                self.kd[j] - self.kd[k]
            ) * actual_velocity
        self._range = k

        p = self.kp[k] * error
        d = -self.kd[k] * actual_velocity
        unclamped = target_velocity + p + self._integral + d + self._bump
        # Anti-windup: integrate only while that does not push further into saturation.
        pushing_out = abs(unclamped) >= self.max_velocity and error * unclamped > 0
        if not pushing_out:
            self._integral += self.ki[k] * error * dt
            self._integral = max(-self.max_integral, min(self.max_integral, self._integral))
            unclamped = target_velocity + p + self._integral + d + self._bump
        output = max(-self.max_velocity, min(self.max_velocity, unclamped))
        self.last = PidTerms(
            k,
            target_velocity,
            p,
            self._integral,
            d,
            self._bump,
            output,
            saturated=output != unclamped,
        )
        return output
