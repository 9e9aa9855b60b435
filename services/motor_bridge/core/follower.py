"""Following the setpoint stream, pure (no bus, no clock, no network): the buffer of
time-stamped setpoints, when a new stream starts, what a stale stream means (carry on, a
jerk-limited hold, a stop), the command guard, the CSV axes' PIDs and following error.

Setpoints may be pushed from another thread than the cycle's (tests, benchmarks): the buffer
is guarded by its own lock, taken for a push, the cycle's sample and a clear.
"""

from __future__ import annotations

import threading

import numpy as np

from common.config import ArmModel
from common.inputs import stamp_problem
from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.core.guards import CommandGuard
from services.motor_bridge.core.pid import SegmentedPid
from services.motor_bridge.core.setpoints import STALE, JerkLimitedHold, Sample, SetpointBuffer
from services.motor_bridge.core.types import FaultEvent
from services.motor_bridge.protocol import codecs

NEW_STREAM_GAP_NS = 200_000_000  # 0.2 s without setpoints ends a stream
SETPOINT_CAPACITY = 512  # a plan published up to ~1 s ahead at the bridge's rate
#: The time window around the bridge's clock: the buffer holds ~1 s at 500 Hz, so a stamp
#: further ahead is never reached by the stream it belongs to; one older than the stale stop
#: (0.5 s at 500 Hz) could only be a stream that has already been stopped for.
SETPOINT_MAX_LEAD_S = 1.0
SETPOINT_MAX_AGE_S = 0.5
#: A CSV axis (the bridge closes its loop) further than its following_error_m from the command
#: for this long trips following_error, as a CSP drive does itself (0x6065/0x6066).
FOLLOWING_ERROR_TIME_S = 0.02


class SetpointFollower:
    def __init__(self, config: BridgeConfig, model: ArmModel, measured: np.ndarray):
        self.config = config
        self.axes = list(config.axes.values())
        self.names = [a.name for a in self.axes]
        self.dt = config.cycle.period_s
        n = len(self.axes)
        self.setpoints = SetpointBuffer(SETPOINT_CAPACITY, n)
        self.lock = threading.Lock()
        self.command = np.array(measured, dtype=float)
        self.command_velocity = np.zeros(n)
        self.command_acceleration = np.zeros(n)
        self.stream_active = False
        self.stale_cycles = 0
        self.hold: JerkLimitedHold | None = None
        limits = [model.joints[name] for name in self.names]
        self.max_acceleration = np.array([j.max_acceleration for j in limits])
        self.max_jerk = np.array([j.max_jerk for j in limits])
        self.guard = CommandGuard.from_config(model, config)
        self.pids = {
            i: SegmentedPid.from_axis(a, max_velocity=limits[i].max_velocity)
            for i, a in enumerate(self.axes)
            if a.mode == "csv"
        }
        self.following_since: dict[int, float] = {}  # CSV axis -> seconds beyond its window

    # ---------------------------------------------------------------- the stream
    def push(
        self, stamp_ns: int, seq: int, position, velocity, now_ns: int
    ) -> tuple[str, str] | None:
        """Keep a setpoint, or say why not: (reason, detail). A setpoint far after the newest
        one starts a new stream: interpolating across the gap from an old plan would be a jump."""
        problem = stamp_problem(stamp_ns, now_ns, SETPOINT_MAX_AGE_S, SETPOINT_MAX_LEAD_S)
        if problem is not None:
            return "stamp", f"stamp_ns: {problem}"
        values = list(map(float, position))  # plain floats: the checks run per value
        violation = self.guard.check_bounds(values, self.command.tolist())
        if violation is not None:
            return "limits", f"position: {violation.message}"
        with self.lock:
            newest = self.setpoints.newest_stamp_ns
            if newest is not None and stamp_ns - newest > NEW_STREAM_GAP_NS:
                self.setpoints.clear()
                newest = None
            step = (
                None if newest is None else self._step_problem(stamp_ns, newest, np.array(values))
            )
            pushed = step is None and self.setpoints.push(stamp_ns, seq, values, velocity)
        if step is not None:
            return "step", f"position: {step}"
        if not pushed:
            return "order", f"seq {seq} / stamp_ns {stamp_ns}: not later than the newest setpoint"
        return None

    def _step_problem(self, stamp_ns: int, newest_ns: int, position: np.ndarray) -> str | None:
        """Whether the way from the newest buffered setpoint to this one breaks the step bound."""
        if stamp_ns <= newest_ns:
            return None  # the buffer drops it as out of order
        cycles = (stamp_ns - newest_ns) / 1e9 / self.dt
        steps = np.abs(position - self.setpoints.newest_position) / max(cycles, 1.0)
        over = np.flatnonzero(steps > np.asarray(self.guard.max_step) + self.guard.tolerance)
        if not len(over):
            return None
        k = int(over[0])
        return (
            f"{self.names[k]} moves {steps[k]:.4g} per cycle from the setpoint before it "
            f"(max_step {self.guard.max_step[k]:g})"
        )

    def sample(self, now_ns: int) -> Sample | None:
        with self.lock:
            return self.setpoints.sample(now_ns)

    @staticmethod
    def streaming(sample: Sample | None) -> bool:
        """A goal streams: this cycle's sample lies within the stream, ahead of it, or less than
        a new stream's gap past its newest setpoint (not a stream that ended a while ago)."""
        return sample is not None and (
            sample.status != STALE or sample.stale_ns <= NEW_STREAM_GAP_NS
        )

    def void(self) -> None:
        """Not following (a stop, a fault, homing): a plan from before it is void."""
        if len(self.setpoints):
            with self.lock:
                self.setpoints.clear()

    # ---------------------------------------------------------------- one cycle
    def track(self, measured: np.ndarray) -> None:
        """Not following: the command is where the drives are, so enabling never jumps."""
        self.command = measured.copy()
        self.command_velocity[:] = 0.0
        self.command_acceleration[:] = 0.0
        self.stream_active, self.stale_cycles, self.hold = False, 0, None
        self.following_since.clear()
        for pid in self.pids.values():
            pid.reset()

    def follow(
        self, sample: Sample | None, measured: np.ndarray, step_scale: float
    ) -> FaultEvent | None:
        """The next command: the interpolated setpoint, or a hold when the setpoints ran out;
        a FaultEvent when the bridge must stop."""
        target = self._target(sample)
        if isinstance(target, FaultEvent):
            return target
        position, velocity = target
        violation = self.guard.check(list(position), list(self.command), step_scale)
        if violation is not None:
            return FaultEvent(violation.code, violation.joint, violation.message)
        self.command_acceleration = (velocity - self.command_velocity) / self.dt
        self.command, self.command_velocity = (
            np.array(position, dtype=float),
            np.array(velocity, dtype=float),
        )
        return self._watch_following(measured, step_scale)

    def _target(self, sample: Sample | None):
        c = self.config.cycle
        if sample is not None and sample.status == "ok":
            self.stream_active, self.stale_cycles, self.hold = True, 0, None
            return np.asarray(sample.position), np.asarray(sample.velocity)
        if not (self.stream_active and sample is not None and sample.status == "stale"):
            return self.command, np.zeros_like(
                self.command
            )  # no stream yet, or ahead of it: stand still
        self.stale_cycles += 1
        # A stream that ended at rest (its last setpoint had zero velocity) is simply held;
        # one that ran out mid-motion is stopped by a jerk-limited hold, then a quick stop.
        ended_at_rest = self.hold is None and bool(
            np.all(np.abs(self.command_velocity) <= self.max_acceleration * self.dt)
        )
        if ended_at_rest:
            return np.asarray(sample.position), np.zeros_like(self.command)
        if self.stale_cycles >= c.stale_stop_cycles:
            return FaultEvent(
                "stale_setpoints",
                None,
                f"no setpoint for {self.stale_cycles} cycles "
                f"({self.stale_cycles * self.dt * 1000:.0f} ms); quick stop",
            )
        if self.stale_cycles < c.stale_hold_cycles:  # a late message: carry on at the last velocity
            return self.command + self.command_velocity * self.dt, self.command_velocity
        if self.hold is None:  # ran out mid-motion: a jerk-limited hold
            self.hold = JerkLimitedHold(
                self.command,
                self.command_velocity,
                self.command_acceleration,
                self.max_acceleration,
                self.max_jerk,
            )
        state = self.hold.step(self.dt)
        return state.position, state.velocity

    def _watch_following(self, measured: np.ndarray, step_scale: float) -> FaultEvent | None:
        for i in self.pids:
            axis = self.axes[i]
            error = float(self.command[i] - measured[i])
            if abs(error) <= axis.following_error:
                self.following_since.pop(i, None)
                continue
            beyond = self.following_since.get(i, 0.0) + self.dt * step_scale
            self.following_since[i] = beyond
            if beyond >= FOLLOWING_ERROR_TIME_S:
                self.following_since.clear()
                return FaultEvent(
                    "following_error",
                    axis.name,
                    f"{axis.name}: {error * 1000:+.1f} mm from "
                    f"its command (window {axis.following_error * 1000:g} mm) for "
                    f"{beyond * 1000:.0f} ms",
                )
        return None

    # ---------------------------------------------------------------- the RPDOs' values
    def targets(
        self,
        following: bool,
        measured: np.ndarray,
        measured_velocity: np.ndarray,
        fb_velocity: list,
        step_scale: float,
    ) -> list[int]:
        out = []
        for i, axis in enumerate(self.axes):
            if axis.mode == "csv":
                v = 0.0
                if following:
                    v = self.pids[i].update(
                        self.command[i],
                        self.command_velocity[i],
                        measured[i],
                        None if fb_velocity[i] is None else measured_velocity[i],
                        self.dt * step_scale,
                    )
                out.append(codecs.velocity_to_counts(axis, v))
            else:
                out.append(codecs.position_to_counts(axis, self.command[i]))
        return out

    def velocity_offsets(self) -> list[int | None]:
        """The command velocity as the drive's feed-forward (0x60B1), where it is mapped."""
        if not self.config.cycle.velocity_offset:
            return [None] * len(self.axes)
        return [
            codecs.velocity_to_counts(a, v) if a.mode == "csp" else None
            for a, v in zip(self.axes, self.command_velocity)
        ]
