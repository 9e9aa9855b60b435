"""The trajectory service's core: goals, cancels, jogs and inputs in; setpoints and statuses
out. Pure: no network and no clock of its own (every call takes the time, integer ns of
`time.time_ns()`), so tests drive it in simulated time.

Setpoints are stamped `lead` ahead. While streaming, a new goal starts from the last
commanded state (position, velocity, acceleration), so preemption is continuous; from idle
it starts from the measured joints, or from the last commanded point when the arm is still
there (the bridge holds a stream that ended at rest).

`tick(now)` takes one immutable `Inputs` snapshot (inputs.py) and samples the motion with it;
the goals, their history and statuses are the `GoalBook`'s (goals.py).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np

from common.config import JOINT_NAMES, PRISMATIC
from common.errors import MessageError, NotReadyError
from common.inputs import DropCounter
from common.keys import Keys
from common.messages import (
    GOAL_MODES,
    OPERATION_ENABLED,
    BaseOdom,
    Fault,
    JointCommand,
    JointState,
    ModeState,
    MotionCancel,
    MotionCancelReply,
    MotionGoal,
    MotionGoalReply,
    MotionStatus,
    TeleopJog,
)
from hybrid_arm.collision.checker import ArmChecker
from hybrid_arm.kinematics.core import ArmKinematics
from services.trajectory.config import TrajectoryConfig
from services.trajectory.goals import Goal, GoalBook, new_goal_id
from services.trajectory.handover import HandoverMixin
from services.trajectory.inputs import TELEOP, Inputs, InputStore
from services.trajectory.late_check import LateCheckMixin
from services.trajectory.late_check import Provisional as Provisional  # imported from here
from services.trajectory.motions import JointMotion, Motion, SequenceMotion
from services.trajectory.online import HoldPoseMotion, JogMotion
from services.trajectory.planner import Planner, Refused
from services.trajectory.profiles import Limits, State
from services.trajectory.reach_goal import plan_reach_motion, reach_info
from services.trajectory.world_check import Recheck, WorldGuard
from services.trajectory.world_motion import WorldMixin

log = logging.getLogger("trajectory")
STATUS_PERIOD_NS = 100_000_000  # progress of the active goal, 10 Hz
SETTLE_TIME_S = 0.1  # settled: within tolerance, and moving less than that per 0.1 s


@dataclass
class Commanded:
    stamp_ns: int
    state: State


class Executor(LateCheckMixin, HandoverMixin, WorldMixin):
    """`drops` counts the inputs dropped before they were acted on (stamps outside the window
    around this host's clock, jogs beyond the limits), per key of `keys`."""

    def __init__(
        self,
        kin: ArmKinematics,
        config: TrajectoryConfig,
        drops: DropCounter | None = None,
        keys: Keys = Keys(),
        checker: ArmChecker | None = None,
    ):
        self.kin, self.config = kin, config
        self.drops = drops if drops is not None else DropCounter("trajectory")
        self.planner = Planner(kin, config, checker)
        self.guard = WorldGuard(self.planner)  # the world check of jogs and holds
        self.limits = Limits.of_model(kin.model)
        self.inputs = InputStore(config, self.limits, self.drops, keys)
        self.goals = GoalBook()
        self.lead_ns = self.inputs.lead_ns
        self.generation = 0  # bumped whenever the motion changes (handover.py)
        self.cancels = 0  # cancels and stop goals so far (they void goals sent before)
        self.motion: Motion | None = None
        self.motion_t0_ns = 0
        self.last: Commanded | None = None
        self.tail_until_ns: int | None = None
        self.faults: list[Fault] = []  # warnings for arm/fault (world_motion.py)
        self.recheck_pending: Recheck | None = None  # the rest of the motion, for a new world
        self._seq = itertools.count(1)
        self._tol = np.array(
            [
                config.settle_tolerance_m if n in PRISMATIC else config.settle_tolerance_rad
                for n in JOINT_NAMES
            ]
        )

    @property
    def motion(self) -> Motion | None:
        return self._motion

    @motion.setter
    def motion(self, motion: Motion | None) -> None:
        self._motion = motion
        self.generation += 1

    @property
    def goal(self) -> Goal | None:
        return self.goals.goal

    # ------------------------------------------------------------------ inputs
    def on_joint_state(self, state: JointState, now_ns: int) -> None:
        self.inputs.on_joint_state(state, now_ns)

    def on_joint_state_payload(self, payload: bytes, now_ns: int) -> None:
        """arm/state/joints as bytes, decoded now (the service decodes only what it uses);
        a bad one is dropped and counted."""
        try:
            self.inputs.on_joint_state(JointState.from_bytes(payload), now_ns)
        except MessageError as exc:
            self.drops.drop(self.inputs.keys.state_joints, str(exc))

    def on_mode(self, mode: ModeState, now_ns: int) -> None:
        self.inputs.on_mode(mode, now_ns)

    def on_odom(self, odom: BaseOdom, now_ns: int) -> bool:
        """Take odometry; False (dropped and counted) when its stamp is outside the window."""
        taken = self.inputs.on_odom(odom, now_ns)
        if taken:
            self.planner.base_x_m = odom.x  # world-frame obstacles, for the goals checked next
        return taken

    def on_jog(self, jog: TeleopJog, now_ns: int) -> bool:
        """Take a jog; False when it is dropped (stamp outside the window, beyond the limits:
        counted) or ignored (wrong mode, a goal active, not ready)."""
        if not self.inputs.jog_acceptable(jog, now_ns):
            return False
        if self.config.supervisor_required and self.inputs.mode_at(now_ns) != TELEOP:
            return False
        if self.goals.active is not None:
            return False
        if not isinstance(self.motion, JogMotion):
            try:
                self._check_drives(now_ns)  # the mode was checked above
            except NotReadyError:
                return False
            start, t0 = self._start_state(now_ns)
            self._begin(JogMotion(self.kin, start, self.limits, self.config, self.guard), t0)
        self.inputs.on_jog(jog, now_ns)
        return True

    # ------------------------------------------------------------------ gates
    def _check_ready(self, now_ns: int) -> None:
        if self.config.supervisor_required:
            mode = self.inputs.mode_at(now_ns)
            if mode is None:
                raise NotReadyError(
                    "mode", "no arm/mode from the supervisor (supervisor.required is true)"
                )
            if mode not in GOAL_MODES:
                raise NotReadyError(
                    "mode", f"the mode is {mode}; goals need {', '.join(GOAL_MODES)}"
                )
        self._check_drives(now_ns)

    def _check_drives(self, now_ns: int) -> None:
        js = self.inputs.joint_state
        if js is None or self.inputs.joint_state_age_s(now_ns) > self.config.state_timeout_s:
            raise NotReadyError("arm/state/joints", "no recent joint state from the motor bridge")
        off = [f"{n} {s}" for n, s in zip(JOINT_NAMES, js.drive_state) if s != OPERATION_ENABLED]
        if off:
            raise NotReadyError("drive_state", f"drives not enabled: {', '.join(off)}")

    def _start_state(self, now_ns: int) -> tuple[State, int]:
        """Where a new motion starts, and when (setpoint time, ns)."""
        if self.motion is not None and self.last is not None:
            return self.last.state, self.last.stamp_ns
        js = self.inputs.joint_state
        assert js is not None  # the gates (_check_drives) came first
        measured = np.array(js.position)
        start = measured
        if self.last is not None and np.all(
            np.abs(self.last.state.position - measured) <= self.config.resume_tolerance_m
        ):
            start = self.last.state.position
        return State.at_rest(start), now_ns + self.lead_ns

    # ------------------------------------------------------------------ goals
    def submit(self, goal: MotionGoal, now_ns: int) -> MotionGoalReply:
        """Accept (replacing the active goal) or refuse a goal; NotReadyError when it cannot be
        taken now. A refused goal changes nothing that is already moving."""
        if goal.type == "stop":
            return self._stop_goal(now_ns)
        self._check_ready(now_ns)
        start, t0 = self._start_state(now_ns)
        try:
            motion = self._plan(goal, start)
        except Refused as exc:
            log.info("refused a %s goal: %s", goal.type, exc)
            return MotionGoalReply(
                goal_id="", duration=None, reason=exc.reason, message=exc.message
            )
        return self._accept(goal.type, motion, t0, now_ns)

    def _plan(self, goal: MotionGoal, start: State) -> Motion:
        p = self.planner
        moving = bool(np.any(start.velocity) or np.any(start.acceleration))
        if goal.type == "joint":
            scaled = self.limits.scaled(goal.speed_scale)
            if not moving or (
                np.all(np.abs(start.velocity) <= scaled.velocity)
                and np.all(np.abs(start.acceleration) <= scaled.acceleration)
            ):
                return p.joint(start, goal.joints, goal.speed_scale)
            # Moving faster than the new goal's limits allow: stop with the full ones first
            # (ruckig would otherwise brake within the smaller limits, far past everything).
            stop = p.stop(start)
            return SequenceMotion(
                [stop, p.joint(State.at_rest(stop.end_position), goal.joints, goal.speed_scale)]
            )
        brake: JointMotion | None = p.stop(start) if moving else None
        rest = start.position if brake is None else brake.end_position
        motion = self._rest_plan(goal, rest)
        return motion if brake is None else SequenceMotion([brake, motion])

    def _rest_plan(self, goal: MotionGoal, rest: np.ndarray) -> Motion:
        """A goal other than stop, from rest at `rest`."""
        p = self.planner
        if goal.type == "joint":  # planned off the owner from a jog or a hold (handover.py)
            return p.joint(State.at_rest(rest), goal.joints, goal.speed_scale)
        if goal.type == "linear":
            return p.linear(rest, goal.position, goal.orientation, goal.speed_scale)
        if goal.type == "reorient":
            return p.reorient(rest, goal.orientation, goal.speed_scale)
        if goal.type == "duck":
            assert goal.under_height is not None and goal.travel is not None  # MotionGoal checks
            return p.duck(rest, goal.under_height, goal.travel, goal.speed_scale)
        if goal.type == "reach":
            return plan_reach_motion(p, rest, goal)
        if self.inputs.odom_at(self.inputs.joint_state_ns + self.lead_ns) is None:  # hold_pose
            raise Refused(
                "no_odometry",
                f"hold_pose needs arm/base/odom newer than {self.config.odom_timeout_s:g} s",
            )
        self.refuse_if_inside("hold_pose", rest)  # it keeps the clearance: it cannot move out
        return HoldPoseMotion(
            State.at_rest(rest),
            self.limits,
            self.kin.lower,
            self.kin.upper,
            self.config,
            self.guard,
        )

    def _stop_goal(self, now_ns: int) -> MotionGoalReply:
        self.cancels += 1
        if self.motion is None or self.last is None:
            goal = Goal(new_goal_id(), "stop")
            self._finish(goal, "succeeded", "", now_ns)
            return MotionGoalReply(goal_id=goal.goal_id, duration=0.0)
        stop = self.planner.stop(self.last.state)
        return self._accept("stop", stop, self.last.stamp_ns, now_ns)

    def _accept(self, goal_type: str, motion: Motion, t0_ns: int, now_ns: int) -> MotionGoalReply:
        goal = Goal(new_goal_id(), goal_type)
        self.goals.replace(goal, now_ns, self._progress(now_ns), self._time_left())
        self._begin(motion, t0_ns)
        self.goals.status(goal, now_ns, 0.0, self._time_left())
        return MotionGoalReply(
            goal_id=goal.goal_id, duration=motion.duration, plan=reach_info(motion)
        )

    def cancel(self, request: MotionCancel, now_ns: int) -> MotionCancelReply:
        if request.goal_id is None:
            self.cancels += 1  # "cancel the active goal": also one still being planned
        active = self.goals.to_cancel(request.goal_id)
        if isinstance(active, MotionCancelReply):
            return active
        stop = self.planner.stop(self.last.state) if self.last is not None else None
        self._finish(active, "cancelled", "cancelled", now_ns)
        if stop is None:
            self.motion = None  # cancelled before its first setpoint: nothing moved
        elif self.motion is not None and self.last is not None:
            self._begin(stop, self.last.stamp_ns)
        return MotionCancelReply(
            goal_id=active.goal_id,
            state="cancelled",
            stop_duration=stop.duration or 0.0 if stop is not None else 0.0,
        )

    # ------------------------------------------------------------------ the stream
    def tick(self, now_ns: int) -> JointCommand | None:
        """The setpoint for now + lead, or None when idle (nothing to stream)."""
        if self.motion is None:
            return None
        t_set = now_ns + self.lead_ns
        if self.last is not None and t_set <= self.last.stamp_ns:
            return None
        inputs = self.inputs.snapshot(now_ns, t_set)
        if self._monitor(inputs):
            return None
        t = (t_set - self.motion_t0_ns) / 1e9
        sample = self.motion.sample(t, inputs)
        state = sample.setpoint
        if sample.abort_reason:
            if self.goals.active is not None:
                self._finish(self.goals.active, "aborted", sample.abort_reason, now_ns)
            self._begin(
                self.planner.stop(self.last.state if self.last is not None else state),
                self.last.stamp_ns if self.last is not None else t_set,
            )
            t = (t_set - self.motion_t0_ns) / 1e9
            state = self.motion.sample(t, inputs).setpoint
        finished = self.motion.finished(t)
        if finished and self.motion.end_position is not None:
            state = State.at_rest(self.motion.end_position)  # held exactly, not ruckig's rounding
        self.last = Commanded(t_set, state)
        goal = self.goals.active
        if finished:
            self._settle(inputs)
        elif goal is not None and now_ns - goal.last_status_ns >= STATUS_PERIOD_NS:
            self.goals.status(goal, now_ns, self.motion.progress(t), self._time_left())
        return JointCommand(
            stamp_ns=t_set,
            seq=next(self._seq),
            position=state.position.tolist(),
            velocity=state.velocity.tolist(),
        )

    def _monitor(self, inputs: Inputs) -> bool:
        """Stop streaming (True) when the arm can no longer follow: drives off, no state, a
        mode that forbids motion. The bridge and the supervisor then stop the drives."""
        js, now_ns = inputs.joint_state, inputs.now_ns
        reason = ""
        if js is None or now_ns - inputs.joint_state_ns > 2.5 * self.config.state_timeout_s * 1e9:
            reason = "no_joint_state"
        elif any(s != OPERATION_ENABLED for s in js.drive_state):
            reason = "drives_not_enabled"
        elif self.config.supervisor_required:
            allowed = (TELEOP,) if isinstance(self.motion, JogMotion) else GOAL_MODES
            if inputs.mode not in allowed:
                reason = f"mode_{inputs.mode or 'unknown'}"
        if not reason:
            return False
        if self.goals.active is not None:
            self._finish(self.goals.active, "aborted", reason, now_ns)
        log.warning("stopped streaming: %s", reason)
        self.motion, self.last, self.tail_until_ns = None, None, None
        return True

    def _settle(self, inputs: Inputs) -> None:
        goal, now_ns = self.goals.active, inputs.now_ns
        if goal is not None:
            if goal.ended_ns is None:
                goal.ended_ns = now_ns
            end = self.motion.end_position if self.motion is not None else None
            js = inputs.joint_state
            assert js is not None  # _monitor stopped the stream without one
            error = np.abs(np.array(js.position) - end) if end is not None else np.zeros(6)
            # at rest too: an axis passing through its target while it overshoots is not settled
            still = np.all(np.abs(np.array(js.velocity)) <= self._tol / SETTLE_TIME_S)
            if np.all(error <= self._tol) and still:
                self._finish(goal, "succeeded", "", now_ns)
            elif now_ns - goal.ended_ns > self.config.settle_timeout_s * 1e9:
                j = int(np.argmax(error / self._tol))
                self._finish(
                    goal,
                    "aborted",
                    f"not_settled: {JOINT_NAMES[j]} is {error[j]:.4g} off its target",
                    now_ns,
                )
            else:
                return
        if self.tail_until_ns is None:
            self.tail_until_ns = now_ns + int(self.config.tail_s * 1e9)
        elif now_ns >= self.tail_until_ns:
            self.motion, self.tail_until_ns = None, None  # idle; the bridge holds the last point

    # ------------------------------------------------------------------ helpers
    def _begin(self, motion: Motion, t0_ns: int) -> None:
        self.motion, self.motion_t0_ns, self.tail_until_ns = motion, t0_ns, None

    def _progress(self, now_ns: int) -> float:
        motion = self.motion
        return motion.progress((now_ns + self.lead_ns - self.motion_t0_ns) / 1e9) if motion else 0.0

    def _time_left(self) -> float | None:
        return self.motion.time_left_s() if self.motion is not None else None

    def _finish(self, goal: Goal, state: str, reason: str, now_ns: int) -> None:
        self.goals.finish(goal, state, reason, now_ns, self._progress(now_ns), self._time_left())

    def drain_statuses(self) -> list[MotionStatus]:
        return self.goals.drain()
