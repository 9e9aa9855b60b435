"""The contract's messages: one frozen dataclass each, msgpack `to_bytes` / `from_bytes`.

Construction validates every field (types, lengths, finiteness, ranges) and normalizes lists
to tuples of floats; a failure is a MessageError naming the field. `from_dict` ignores
unknown keys, as the contract says, and prefixes field names with their place in a batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from common.errors import MessageError
from common.fields import (
    boolean,
    integer,
    items,
    mapping,
    number,
    optional,
    text,
    text_list,
    vector,
)
from common.message_base import Message
from common.message_base import now_ns as now_ns
from common.message_base import pack as pack
from common.message_base import spec as _spec
from common.message_base import unpack as unpack

ENCODING = "application/msgpack"
#: The contract's version: bumped on any change a client of an older version would misread.
#: Clients refuse a stack whose `arm/info` reports another version (docs/protocol.md).
CONTRACT_VERSION = 1
MODES = ("OFF", "HOMING", "READY", "MOVING", "TELEOP", "HOLD_POSE", "FAULT", "ESTOP")
REQUESTS = ("enable", "disable", "home", "teleop", "ready", "reset", "estop", "release")
GOAL_TYPES = ("joint", "linear", "reorient", "duck", "hold_pose", "stop", "reach")
GOAL_STATES = ("active", "succeeded", "aborted", "cancelled")
#: The modes in which the trajectory service takes a goal (and the supervisor shows one).
GOAL_MODES = ("READY", "MOVING", "HOLD_POSE")
#: The drive state in which a drive follows setpoints (CiA 402's name).
OPERATION_ENABLED = "OPERATION ENABLED"
#: The contract's drive_state strings: the state names of CiA 402 (IEC 61800-7-201).
DRIVE_STATES = (
    "NOT READY TO SWITCH ON",
    "SWITCH ON DISABLED",
    "READY TO SWITCH ON",
    "SWITCHED ON",
    OPERATION_ENABLED,
    "QUICK STOP ACTIVE",
    "FAULT REACTION ACTIVE",
    "FAULT",
)
GOAL_ID_MAX_LEN = 128  # goal ids are ours (short); a longer one cannot name a goal
_REQUEST_ERRORS = (
    "bad_request",
    "too_large",
    "not_ready",
    "invalid_transition",
    "busy",
    "internal",
)
_WORLD_ERRORS = ("collision", "no_path")  # goals checked against the world (issue 16)
ERROR_CODES = _REQUEST_ERRORS + _WORLD_ERRORS


# ---------------------------------------------------------------------------- kinematics
def _unit_quaternion(name: str, q: tuple | None) -> None:
    if q is not None:
        norm = math.sqrt(sum(v * v for v in q))
        if abs(norm - 1.0) > 1e-6:
            raise MessageError(name, f"expected a unit quaternion [x, y, z, w], norm is {norm:.9g}")


@dataclass(frozen=True)
class IKRequest(Message):
    """One pose for arm/ik: a full orientation, or the paper's pitch (+ roll) with yaw free."""

    position: tuple = _spec(vector(3))
    orientation: tuple | None = _spec(optional(vector(4)), None)
    pitch: float | None = _spec(optional(number(-math.pi / 2, math.pi / 2)), None)
    roll: float | None = _spec(optional(number()), None)
    step: float | None = _spec(optional(number(0.0, lo_open=True)), None)
    seed: tuple | None = _spec(optional(vector(6)), None)
    max_solutions: int | None = _spec(optional(integer(1)), None)

    def validate(self) -> None:
        if (self.orientation is None) == (self.pitch is None):
            raise MessageError(
                "orientation", "give exactly one of orientation (full pose) and pitch (yaw free)"
            )
        _unit_quaternion("orientation", self.orientation)
        if self.orientation is not None and self.roll is not None:
            raise MessageError("roll", "roll goes with pitch, not with a full orientation")


@dataclass(frozen=True)
class IKReply(Message):
    solutions: tuple = _spec(lambda n, v: tuple(vector(6)(f"{n}[{i}]", s) for i, s in enumerate(v)))
    reason: str = _spec(text(), "")


@dataclass(frozen=True)
class FKReply(Message):
    position: tuple = _spec(vector(3))
    orientation: tuple = _spec(vector(4))
    within_limits: bool = _spec(boolean)


# ---------------------------------------------------------------------------- state and commands
@dataclass(frozen=True)
class JointState(Message):
    stamp_ns: int = _spec(integer(0))
    cycle: int = _spec(integer(0))
    position: tuple = _spec(vector(6))
    velocity: tuple = _spec(vector(6))
    effort: tuple = _spec(vector(6))
    drive_state: tuple = _spec(text_list(6, DRIVE_STATES))
    # ours: the bridge's latched fault code while one is latched (omitted when none), so a
    # supervisor that restarts finds the arm still faulted instead of starting in OFF
    fault: str | None = _spec(optional(text()), None)


@dataclass(frozen=True)
class ToolState(Message):
    stamp_ns: int = _spec(integer(0))
    position: tuple = _spec(vector(3))
    orientation: tuple = _spec(vector(4))


@dataclass(frozen=True)
class JointCommand(Message):
    stamp_ns: int = _spec(integer(0))
    seq: int = _spec(integer(0))
    position: tuple = _spec(vector(6))
    velocity: tuple = _spec(vector(6))


@dataclass(frozen=True)
class BaseOdom(Message):
    stamp_ns: int = _spec(integer(0))
    x: float = _spec(number())
    vx: float = _spec(number())


@dataclass(frozen=True)
class TeleopJog(Message):
    stamp_ns: int = _spec(integer(0))
    frame: str = _spec(text(("joint", "tool")))
    velocity: tuple = _spec(vector(6))


@dataclass(frozen=True)
class Fault(Message):
    stamp_ns: int = _spec(integer(0))
    source: str = _spec(text())
    code: str = _spec(text())
    message: str = _spec(text())
    severity: str = _spec(text(("info", "warning", "error", "fatal")))


@dataclass(frozen=True)
class BridgeStats(Message):
    stamp_ns: int = _spec(integer(0))
    rate_hz: float = _spec(number(0.0))
    period_p50_us: float = _spec(number(0.0))
    period_p99_us: float = _spec(number(0.0))
    period_max_us: float = _spec(number(0.0))
    overruns: int = _spec(integer(0))
    bus_load: float = _spec(number(0.0))


@dataclass(frozen=True)
class DriveCommand(Message):
    """arm/cmd/{enable, disable, quick_stop, fault_reset}: a map (possibly empty); anything else
    (random bytes, an int, a list, JSON text) is refused before the drives are touched."""


@dataclass(frozen=True)
class HomeCommand(Message):
    """arm/cmd/home: `axes` to home in order (default: all, the bridge's order)."""

    axes: tuple | None = _spec(optional(text_list()), None)


# ---------------------------------------------------------------------------- modes and motion
@dataclass(frozen=True)
class ModeState(Message):
    stamp_ns: int = _spec(integer(0))
    mode: str = _spec(text(MODES))
    since_ns: int = _spec(integer(0))
    reason: str = _spec(text(), "")
    missing: tuple = _spec(text_list(), ())  # ours: required services without a liveliness token


@dataclass(frozen=True)
class ModeRequest(Message):
    request: str = _spec(text(REQUESTS))


@dataclass(frozen=True)
class ModeReply(Message):
    mode: str = _spec(text(MODES))


#: The fields each goal type needs (beyond type and speed_scale); others are ignored.
GOAL_FIELDS = {
    "joint": ("joints",),
    "linear": ("position",),
    "reorient": ("orientation",),
    "duck": ("under_height", "travel"),
    "hold_pose": (),
    "stop": (),
    "reach": ("position",),  # and exactly one of orientation and pitch (MotionGoal.validate)
}
#: The longest final straight approach of a reach goal (m).
MAX_APPROACH_M = 1.0


@dataclass(frozen=True)
class MotionGoal(Message):
    """A request on arm/motion/goal. Which fields are required depends on `type`. speed_scale
    has a floor of 0.001 (ours; the contract says 0 < s): below it ruckig's numbers fail (at
    1e-5 its jerk s^3 underflows its tolerances) and any real motion is too long to check."""

    type: str = _spec(text(GOAL_TYPES))
    joints: tuple | None = _spec(optional(vector(6)), None)
    position: tuple | None = _spec(optional(vector(3)), None)
    orientation: tuple | None = _spec(optional(vector(4)), None)
    under_height: float | None = _spec(optional(number()), None)
    travel: float | None = _spec(optional(number()), None)
    speed_scale: float = _spec(number(1e-3, 1.0), 1.0)
    # reach: the paper's pose form (yaw free) and the final straight approach
    pitch: float | None = _spec(optional(number(-math.pi / 2, math.pi / 2)), None)
    roll: float | None = _spec(optional(number(-math.pi, math.pi)), None)
    approach: float | None = _spec(optional(number(0.0, MAX_APPROACH_M)), None)

    def validate(self) -> None:
        for name in GOAL_FIELDS[self.type]:
            if getattr(self, name) is None:
                raise MessageError(name, f"missing (required for a {self.type} goal)")
        _unit_quaternion("orientation", self.orientation)
        if self.type == "reach":
            if (self.orientation is None) == (self.pitch is None):
                raise MessageError(
                    "orientation",
                    "give exactly one of orientation (full pose) and pitch (yaw free) for a "
                    "reach goal",
                )
            if self.orientation is not None and self.roll is not None:
                raise MessageError("roll", "roll goes with pitch, not with a full orientation")


@dataclass(frozen=True)
class ReachPlanInfo(Message):
    """What a reach goal's planner chose: the joints at the target, whether the route ducked
    under an obstacle by the split, the smallest clearance to an obstacle along it (m; null in
    a world with none) and the goal's duration (s)."""

    solution: tuple = _spec(vector(6))
    ducked: bool = _spec(boolean)
    duration: float = _spec(number(0.0))
    clearance: float | None = _spec(optional(number()), None, keep_none=True)  # null: no obstacle


def _reach_plan(name: str, value: Any) -> ReachPlanInfo:
    if isinstance(value, ReachPlanInfo):
        return value
    return ReachPlanInfo.from_dict(value, prefix=f"{name}.")


_reach_plan.schema = {"type": "object"}  # type: ignore[attr-defined]


@dataclass(frozen=True)
class MotionGoalReply(Message):
    """An accepted goal has a goal_id (duration null when open-ended, as hold_pose); a refused
    one has an empty goal_id, `reason` (a code) and `message` (what, where)."""

    goal_id: str = _spec(text())
    duration: float | None = _spec(optional(number(0.0)), None, keep_none=True)
    reason: str = _spec(text(), "")
    message: str = _spec(text(), "")
    plan: ReachPlanInfo | None = _spec(optional(_reach_plan), None)  # reach goals only

    @property
    def accepted(self) -> bool:
        return bool(self.goal_id)


@dataclass(frozen=True)
class MotionCancel(Message):
    goal_id: str | None = _spec(optional(text(max_len=GOAL_ID_MAX_LEN)), None)


@dataclass(frozen=True)
class MotionCancelReply(Message):
    goal_id: str = _spec(text())
    state: str = _spec(text(GOAL_STATES + ("idle",)))
    stop_duration: float = _spec(number(0.0), 0.0)


@dataclass(frozen=True)
class MotionStatus(Message):
    stamp_ns: int = _spec(integer(0))
    goal_id: str = _spec(text())
    type: str = _spec(text(GOAL_TYPES))
    state: str = _spec(text(GOAL_STATES))
    progress: float = _spec(number(0.0, 1.0))
    reason: str = _spec(text(), "")
    hold_time_left_s: float | None = _spec(optional(number(0.0)), None)  # hold_pose only


@dataclass(frozen=True)
class ErrorReply(Message):
    """The payload of every reply_err: a contract code and a message naming the field."""

    error: str = _spec(text(ERROR_CODES))
    message: str = _spec(text())


def batch_items(data: Any, key: str, max_len: int) -> list | None:
    """The list under `key` when `data` is a batch request, else None (a single request)."""
    if isinstance(data, dict) and key in data:
        return items(key, data[key], max_len)
    return None


@dataclass(frozen=True)
class ServiceInfo(Message):
    """arm/info: one reply per running service (a get with target ALL collects them)."""

    service: str = _spec(text())
    version: str = _spec(text())
    contract: int = _spec(integer(0))
    arm_model: str = _spec(text())


# ---------------------------------------------------------------------------- recording (ours)
@dataclass(frozen=True)
class AliveEvent(Message):
    """A liveliness token appearing or going, as the recorder writes it (on the token's key)."""

    stamp_ns: int = _spec(integer(0))
    key: str = _spec(text())
    alive: bool = _spec(boolean)


@dataclass(frozen=True)
class RecorderStats(Message):
    """arm/recorder/stats, 1 Hz: what the recorder has written to its current file."""

    stamp_ns: int = _spec(integer(0))
    path: str = _spec(text())
    messages: int = _spec(integer(0))
    bytes: int = _spec(integer(0))
    dropped: int = _spec(integer(0))  # gaps in seq / cycle, since the start
    jumps: int = _spec(integer(0), 0)  # seq / cycle restarts and jumps (not counted as dropped)


@dataclass(frozen=True)
class TrajectoryLog(Message):
    """arm/log/trajectory: every goal and cancel as the trajectory service took it (queries are
    not seen by subscribers), with the time it used: a log replays the service from its inputs."""

    stamp_ns: int = _spec(integer(0))
    event: str = _spec(text(("goal", "cancel")))
    request: dict = _spec(mapping)
    reply: dict = _spec(mapping)


@dataclass(frozen=True)
class SupervisorLog(Message):
    """arm/log/supervisor: the supervisor's inputs that are not publications: a mode request
    taken, and the end of its actions (error empty on success)."""

    stamp_ns: int = _spec(integer(0))
    event: str = _spec(text(("request", "finish")))
    request: str = _spec(text(REQUESTS))
    error: str = _spec(text(), "")
