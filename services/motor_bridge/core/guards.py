"""Checks on every cycle's commanded positions before anything goes to the drives. Pure.

A violation is never clamped into range: silently bending a command hides the fault that
produced it. `check` returns the first `Violation` (or None) and the caller makes it a fault.
Checks, in order: finite values, joint limits, carriage gap (order and minimum spacing),
linkage not flat (maximum spacing), the carriages' braking margin, per-cycle step bound.

Braking margin: a command is refused when a quick stop from it could no longer end within the
carriage spacing bounds. Each carriage brakes on its own, at its drive's quick-stop
deceleration, after the trip's controlword reaches it (REACTION_CYCLES); the spacing a stop
ends at is the commanded spacing plus both carriages' stopping displacements. The carriages'
speeds are the commanded steps over the time between samples, not the setpoints' own velocity
field, which a sender may get wrong.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from common.config import JOINT_NAMES, PRISMATIC
from services.motor_bridge.config import sim_quick_stop_deceleration

NOT_FINITE = "not_finite"
JOINT_LIMIT = "joint_limit"
CARRIAGE_GAP = "carriage_gap"
LINKAGE_FLAT = "linkage_flat"
STEP_BOUND = "step_bound"
#: Cycles from the trip to the drive braking: the quick-stop controlword goes out with this
#: cycle's SYNC and a drive applies what it received at the next one.
REACTION_CYCLES = 2
#: Braking-margin slack, as a multiple of reaction^3 * max_jerk (6.4 um at 500 Hz): a plan
#: within the carriages' jerk limit that stops exactly at a spacing bound is predicted to
#: overrun it by at most (2/3) reaction^3 max_jerk in its last, jerk-limited micrometres, 1.28
#: with the speed taken as the step over the last period (worst over 1 mm/s..1.5 m/s); such a
#: plan must never trip.
BRAKING_SLACK = 2.0


@dataclass(frozen=True)
class Violation:
    code: str
    joint: str  # for the spacing checks: slider2, whose offset from slider1 is bounded
    value: float  # the offending value (position, spacing or step), SI
    bound: float  # the bound it broke
    message: str


def _unit(name: str) -> str:
    return "m" if name in PRISMATIC else "rad"


def _not_further_out(value: float, previous: float, lo: float, hi: float) -> bool:
    """True when `previous` was already outside [lo, hi] and `value` is no further out on that
    side."""
    if previous > hi:
        return value <= previous
    if previous < lo:
        return value >= previous
    return False


class CommandGuard:
    """`max_step` per axis in joint order (m or rad per cycle); `tolerance` forgives
    rounding at a bound (1e-9 m or rad, the kinematics' exactness)."""

    def __init__(
        self,
        model,
        max_step: Sequence[float],
        tolerance: float = 1e-9,
        period_s: float | None = None,
        quick_stop_decel: Sequence[float] | None = None,
    ):
        """With `period_s` and `quick_stop_decel` (m/s^2 of slider1, slider2) the braking
        margin is checked too."""
        if len(max_step) != len(JOINT_NAMES):
            raise ValueError(f"max_step: expected {len(JOINT_NAMES)} values, got {len(max_step)}")
        self.lower, self.upper = model.limits_array()
        self.min_spacing = model.min_carriage_spacing_m
        self.max_spacing = model.max_carriage_spacing_m
        self.max_step = tuple(float(s) for s in max_step)
        self.tolerance = float(tolerance)
        self.period_s = period_s
        self.quick_stop_decel = (
            None if quick_stop_decel is None else tuple(float(a) for a in quick_stop_decel)
        )
        if self.quick_stop_decel is not None and (
            len(self.quick_stop_decel) != 2 or min(self.quick_stop_decel) <= 0
        ):
            raise ValueError(f"quick_stop_decel: expected two values > 0, got {quick_stop_decel}")
        self.reaction_s = REACTION_CYCLES * period_s if period_s else 0.0
        jerk = max(model.joints[n].max_jerk for n in JOINT_NAMES[:2])
        self.braking_slack = BRAKING_SLACK * self.reaction_s**3 * jerk

    @classmethod
    def from_config(cls, model, bridge_config, tolerance: float = 1e-9) -> CommandGuard:
        return cls(
            model,
            [bridge_config.axes[n].max_step for n in JOINT_NAMES],
            tolerance,
            bridge_config.cycle.period_s,
            quick_stop_decelerations(bridge_config),
        )

    def check(
        self,
        commanded: Sequence[float],
        previous: Sequence[float] | None = None,
        step_scale: float = 1.0,
    ) -> Violation | None:
        """The first violation of `commanded` (SI, joint order), or None when it may be sent.
        Without `previous` (the first command after enable) the step bound and the braking
        margin are skipped."""
        violation = self.check_bounds(commanded, previous)
        if violation is None and previous is not None:
            violation = self._braking(commanded, previous, step_scale) or self._steps(
                commanded, previous, step_scale
            )
        return violation

    def check_bounds(
        self, commanded: Sequence[float], reference: Sequence[float] | None = None
    ) -> Violation | None:
        """Finite values, joint limits and the spacing bounds only (a setpoint on arrival).
        Outside a bound, a value no further out than `reference`'s is allowed (a way back)."""
        if len(commanded) != len(JOINT_NAMES):
            raise ValueError(f"commanded: expected {len(JOINT_NAMES)} values, got {len(commanded)}")
        tol, previous = self.tolerance, reference
        for name, q in zip(JOINT_NAMES, commanded):
            if not math.isfinite(q):
                return Violation(
                    NOT_FINITE, name, q, math.nan, f"{name}: commanded {q!r} is not finite"
                )
        for k, (name, q, lo, hi) in enumerate(zip(JOINT_NAMES, commanded, self.lower, self.upper)):
            if previous is not None and _not_further_out(q, previous[k], lo - tol, hi + tol):
                # outside (a quick stop coasted past the limit): holding or returning is allowed
                continue
            if q < lo - tol or q > hi + tol:
                bound = lo if q < lo else hi
                side = "below the minimum" if q < lo else "above the maximum"
                return Violation(
                    JOINT_LIMIT,
                    name,
                    q,
                    bound,
                    f"{name}: commanded {q:.6g} {_unit(name)} is {side} {bound:.6g} {_unit(name)}",
                )
        spacing = commanded[1] - commanded[0]
        previous_spacing = None if previous is None else previous[1] - previous[0]
        if previous_spacing is not None and _not_further_out(
            spacing, previous_spacing, self.min_spacing - tol, self.max_spacing + tol
        ):
            pass
        elif spacing < self.min_spacing - tol:
            why = "slider2 is behind slider1" if spacing < 0 else "carriages too close"
            return Violation(
                CARRIAGE_GAP,
                "slider2",
                spacing,
                self.min_spacing,
                f"slider2 - slider1 = {spacing:.6g} m is below the minimum carriage spacing "
                f"{self.min_spacing:.6g} m ({why})",
            )
        elif spacing > self.max_spacing + tol:
            return Violation(
                LINKAGE_FLAT,
                "slider2",
                spacing,
                self.max_spacing,
                f"slider2 - slider1 = {spacing:.6g} m is above the maximum carriage spacing "
                f"{self.max_spacing:.6g} m (the linkage would be flatter than allowed)",
            )
        return None

    def stop_spacing(
        self, commanded: Sequence[float], previous: Sequence[float], step_scale: float = 1.0
    ) -> float:
        """The carriage spacing a quick stop tripped after `commanded` would end at (m)."""
        if self.period_s is None or self.quick_stop_decel is None:
            raise ValueError("stop_spacing: needs the guard's period_s and quick_stop_decel")
        dt = self.period_s * step_scale
        shift = []
        for k, decel in enumerate(self.quick_stop_decel):
            v = (commanded[k] - previous[k]) / dt
            shift.append(v * self.reaction_s + v * abs(v) / (2 * decel))
        return commanded[1] - commanded[0] + shift[1] - shift[0]

    def _braking(self, commanded, previous, step_scale: float) -> Violation | None:
        if self.quick_stop_decel is None or not self.period_s:
            return None
        spacing, previous_spacing = commanded[1] - commanded[0], previous[1] - previous[0]
        end = self.stop_spacing(commanded, previous, step_scale)
        closing_speed = (previous_spacing - spacing) / (self.period_s * step_scale)
        slack = self.braking_slack + self.tolerance
        if spacing < previous_spacing and end < self.min_spacing - slack:
            return Violation(
                CARRIAGE_GAP,
                "slider2",
                end,
                self.min_spacing,
                f"slider2 - slider1 = {spacing:.6g} m closing at {closing_speed:.3g} m/s: a quick "
                "stop "
                f"would end at {end:.6g} m, below the minimum carriage spacing "
                f"{self.min_spacing:.6g} m "
                f"(braking margin)",
            )
        if spacing > previous_spacing and end > self.max_spacing + slack:
            return Violation(
                LINKAGE_FLAT,
                "slider2",
                end,
                self.max_spacing,
                f"slider2 - slider1 = {spacing:.6g} m opening at {-closing_speed:.3g} m/s: a quick "
                "stop "
                f"would end at {end:.6g} m, above the maximum carriage spacing "
                f"{self.max_spacing:.6g} m "
                f"(braking margin)",
            )
        return None

    def _steps(self, commanded, previous, step_scale: float) -> Violation | None:
        tol = self.tolerance
        for name, q, q0, bound in zip(JOINT_NAMES, commanded, previous, self.max_step):
            bound *= step_scale
            step = q - q0
            if abs(step) > bound + tol:
                return Violation(
                    STEP_BOUND,
                    name,
                    step,
                    bound,
                    f"{name}: commanded step {step:.6g} {_unit(name)} in one cycle exceeds "
                    f"max_step {bound:.6g} {_unit(name)}",
                )
        return None


def quick_stop_decelerations(bridge_config) -> tuple[float, float]:
    """The quick-stop deceleration (m/s^2) of slider1 and slider2, for the braking margin.

    The drives' own 0x6085 is what brakes them: a carriage's `quick_stop_deceleration_m_s2` in
    bridge.toml is written there at start-up (and read back), so the margin and the drive agree.
    Without it, this takes the value the simulated drives brake with: half the peak force over
    the moved mass, and no harder than stopping from their velocity limit in 0.1 s
    (config.sim_quick_stop_deceleration)."""
    out = []
    for name in JOINT_NAMES[:2]:
        decel = getattr(bridge_config.axes[name], "quick_stop_deceleration", None)
        if decel is None:
            decel = sim_quick_stop_deceleration(
                bridge_config, name
            )  # the simulated drive's own value
        out.append(float(decel))
    return out[0], out[1]
