"""The reach planner's messages: the target, the legs, the plan and the refusal (pure).

Re-exported by `hybrid_arm.collision.reach`, which is where callers import them from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.errors import MessageError

REASONS = ("unreachable", "blocked", "approach_collides")
MAX_APPROACH_M = 1.0


def as_vector(name: str, value, length: int) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MessageError(name, f"expected {length} numbers, got {value!r:.80}") from None
    if out.shape != (length,):
        raise MessageError(name, f"expected {length} numbers, got {out.size}")
    if not np.isfinite(out).all():
        raise MessageError(name, "expected finite numbers")
    return out


def _angle(name: str, value, bound: float) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MessageError(name, f"expected a finite angle in rad, got {value!r:.40}")
    if abs(value) > bound + 1e-12:
        raise MessageError(name, f"expected |{name}| <= {bound:.6g} rad, got {value:.6g}")
    return float(value)


@dataclass(frozen=True)
class ReachTarget:
    """A target pose in frame A: position + orientation (unit quaternion [x, y, z, w]), or the
    paper's position + pitch (elevation of the approach axis, rad) [+ roll; None: roll free].
    `approach_m`: the final straight approach along the tool's z axis."""

    position_m: np.ndarray
    orientation: np.ndarray | None = None
    pitch_rad: float | None = None
    roll_rad: float | None = None
    approach_m: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "position_m", as_vector("position_m", self.position_m, 3))
        if (self.orientation is None) == (self.pitch_rad is None):
            raise MessageError("orientation", "give exactly one of orientation and pitch_rad")
        if self.orientation is not None:
            q = as_vector("orientation", self.orientation, 4)
            if abs(np.linalg.norm(q) - 1.0) > 1e-6:
                raise MessageError("orientation", "expected a unit quaternion [x, y, z, w]")
            object.__setattr__(self, "orientation", q / np.linalg.norm(q))
            if self.roll_rad is not None:
                raise MessageError("roll_rad", "only with pitch_rad (the orientation holds it)")
        object.__setattr__(self, "pitch_rad", _angle("pitch_rad", self.pitch_rad, math.pi / 2))
        object.__setattr__(self, "roll_rad", _angle("roll_rad", self.roll_rad, math.pi))
        a = self.approach_m
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a):
            raise MessageError("approach_m", f"expected a finite length in m, got {a!r:.40}")
        if not 0.0 <= a <= MAX_APPROACH_M:
            raise MessageError("approach_m", f"expected 0 to {MAX_APPROACH_M:g} m, got {a:.6g}")
        object.__setattr__(self, "approach_m", float(a))


@dataclass(frozen=True)
class JointLeg:
    """Rest to rest along a straight line in joint space, to `joints`."""

    joints: np.ndarray
    purpose: str  # "lower", "travel", "rise", "move", "stow", "approach"


@dataclass(frozen=True)
class LinearLeg:
    """A straight line of the end point to `position_m`, orientation fixed; `joints` is the IK
    solution at its end, on the branch the leg starts on."""

    position_m: np.ndarray
    orientation: np.ndarray
    joints: np.ndarray
    purpose: str = "approach"


@dataclass(frozen=True)
class ReachPlan:
    legs: tuple[JointLeg | LinearLeg, ...]
    solution: np.ndarray  # (6,) the joints at the target
    ducked: bool  # a waypoint lower than both the start and the pre-approach pose
    clearance_m: float  # smallest sampled clearance to an obstacle along the legs
    route: str = "straight"  # which route: "straight", "under", "over", "around", ...
    estimated_duration_s: float = 0.0  # the planner's own estimate (T's profile is the truth)
    candidates: int = 0  # IK solutions considered
    legs_checked: int = 0


@dataclass(frozen=True)
class NoPath:
    reason: str  # one of REASONS
    message: str


@dataclass(frozen=True)
class ReachLimits:
    """What the planner needs besides the kinematics' position limits and carriage
    constraints: velocity and acceleration (6,) for its duration estimate, and the wrist and
    elbow singularity bounds a linear approach must keep (the trajectory's checks)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray | None = None
    min_sin_joint3: float = 0.035
    min_cos_joint1: float = 0.035
    ik_step_m: float | None = None  # the family's slider1 step; None: the model's (1 mm)

    @classmethod
    def of_model(cls, model) -> ReachLimits:
        from common.config import JOINT_NAMES

        j = [model.joints[n] for n in JOINT_NAMES]
        return cls(
            np.array([x.max_velocity for x in j]),
            np.array([x.max_acceleration for x in j]),
            np.array([x.max_jerk for x in j]),
        )

    @classmethod
    def of(cls, limits, model) -> ReachLimits:
        """ReachLimits from None (the model's), itself, or any object with velocity,
        acceleration (and jerk) arrays, like the trajectory's profiles.Limits."""
        if limits is None:
            return cls.of_model(model)
        if isinstance(limits, ReachLimits):
            return limits
        return cls(
            np.asarray(limits.velocity, float),
            np.asarray(limits.acceleration, float),
            None if getattr(limits, "jerk", None) is None else np.asarray(limits.jerk, float),
        )
