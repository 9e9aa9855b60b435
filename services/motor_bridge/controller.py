"""The bridge's per-cycle decisions, pure (no bus, no clock, no network): from what the drives
reported, the newest setpoints and the operator's requests, to the controlwords and targets of
the next RPDOs, the measured joint state, and fault events.

Lifecycle per axis follows CiA 402 without blocking: each cycle sends the one controlword that
moves a drive a step towards its target state. Until every drive is OPERATION ENABLED the
command tracks the measured position, so enabling never jumps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import ArmModel
from services.motor_bridge import cia402, codecs
from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.drive_checks import (ENABLE_STALL_S, HOMING_START_TIMEOUT_S,  # noqa: F401 (re-exported)
                                                 DriveChecks, FaultEvent)
from services.motor_bridge.guards import CommandGuard
from services.motor_bridge.hardware import BusEvent, Feedback
from services.motor_bridge.pid import SegmentedPid
from services.motor_bridge.setpoints import JerkLimitedHold, Sample

REQUESTS = ("enable", "disable", "quick_stop", "fault_reset")
#: After a late cycle the step bound widens with the time that passed, up to this many
#: periods (50 ms at 500 Hz; a longer stall has faulted on missing TPDOs or setpoints anyway).
MAX_STEP_SCALE = 25.0
#: A CSV axis (the bridge closes its loop) further than its following_error_m from the command
#: for this long trips following_error, as a CSP drive does itself (0x6065/0x6066).
FOLLOWING_ERROR_TIME_S = 0.02
#: disable from QUICK STOP ACTIVE waits for the stop (bit 10) this long, then disables anyway.
QUICK_STOP_DISABLE_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class CycleOutput:
    controlwords: list[int]
    targets: list[int]              # counts (CSP) or counts/s (CSV)
    velocity_offsets: list[int | None]   # counts/s for RPDO2 (CSP axes with cycle.velocity_offset)
    position: list[float]           # measured, SI
    velocity: list[float]
    effort: list[float]             # N m at the motor
    drive_state: list[str]
    faults: list[FaultEvent]


class BridgeController(DriveChecks):
    def __init__(self, config: BridgeConfig, model: ArmModel, initial_counts: list[int]):
        self.config, self.model = config, model
        self.axes = list(config.axes.values())
        self.names = [a.name for a in self.axes]
        self.dt = config.cycle.period_s
        n = len(self.axes)
        self.measured = np.array([codecs.counts_to_position(a, c) for a, c in zip(self.axes, initial_counts)])
        self.measured_velocity = np.zeros(n)
        self.command = self.measured.copy()
        self.command_velocity = np.zeros(n)
        self.command_acceleration = np.zeros(n)
        self.states = [cia402.SWITCH_ON_DISABLED] * n
        self.statuswords = [0] * n
        self.homing_axis: int | None = None    # the axis in homing mode (the service switched it over SDO)
        self.homing_cycles = 0
        self.target_state = cia402.SWITCH_ON_DISABLED
        self.quick_stop = False
        self.fault: FaultEvent | None = None
        self.resetting = False       # fault reset under way: edges on bit 7 until no drive is in FAULT
        self.previous_cw = [0] * n
        self.missed = [0] * n
        self.heartbeat_lost = [False] * n
        self.stream_active = False
        self.step_scale = 1.0
        self.stale_cycles = 0
        self.hold: JerkLimitedHold | None = None
        limits = [model.joints[name] for name in self.names]
        self.max_acceleration = np.array([j.max_acceleration for j in limits])
        self.max_jerk = np.array([j.max_jerk for j in limits])
        self.guard = CommandGuard.from_config(model, config)
        self.pids = {i: SegmentedPid.from_axis(a, max_velocity=limits[i].max_velocity)
                     for i, a in enumerate(self.axes) if a.mode == "csv"}
        self.following_since: dict[int, float] = {}     # CSV axis -> seconds beyond its window
        self.homing_seen: list[str] = []      # statusword bits 13/12/10 seen since the start edge
        self.homing_progress = False
        self.disable_requested = False
        self.quick_stop_cycles = [0] * n
        self.enable_cycles = [0] * n          # cycles short of OPERATION ENABLED while enabling
        self.reconfiguring: set[str] = set()  # axes re-configuring after a reboot

    # ---------------------------------------------------------------- requests
    def request(self, what: str) -> None:
        """enable, disable, quick_stop, fault_reset, home:<axis index> or home_done; takes
        effect over the next cycles."""
        if what.startswith("home:"):
            if not self.all_enabled or self.fault is not None:
                raise RuntimeError("homing needs every drive OPERATION ENABLED and no latched fault")
            self.homing_axis, self.homing_cycles = int(what.split(":")[1]), 0
            self.homing_seen, self.homing_progress = [], False
            return
        if what == "home_done":
            self.homing_axis = None
            return
        if what.startswith("trip:"):     # trip:<code>:<message>, the bridge's own stop: latched until a reset
            code, _, message = what[len("trip:"):].partition(":")
            self.homing_axis = None
            self._trip(FaultEvent(code, None, message), [])
            return
        if what in ("disable", "quick_stop", "fault_reset"):
            self.homing_axis = None         # a stop ends a homing run; it never resumes by itself
        if what == "enable":
            if self.fault is not None:
                raise RuntimeError(f"latched fault {self.fault.code}: {self.fault.message}; send fault_reset first")
            self.quick_stop = self.disable_requested = False
            self.enable_cycles = [0] * len(self.axes)
            self.target_state = cia402.OPERATION_ENABLED
        elif what == "disable":
            self.disable_requested = True     # out of QUICK STOP ACTIVE too, once stopped
            self.target_state = cia402.SWITCH_ON_DISABLED
        elif what == "quick_stop":
            self.quick_stop, self.disable_requested = True, False
            self.target_state = cia402.SWITCH_ON_DISABLED
        elif what == "fault_reset":
            self.resetting, self.quick_stop, self.disable_requested = True, False, False
            self.target_state = cia402.SWITCH_ON_DISABLED
            # Forget what was reported so a cause that persists is reported (and latched) again.
            self.heartbeat_lost = [False] * len(self.axes)
            self.missed = [0] * len(self.axes)
        else:
            raise ValueError(f"request: expected one of {', '.join(REQUESTS)}, got {what!r}")

    def _trip(self, event: FaultEvent, faults: list[FaultEvent]) -> None:
        faults.append(event)
        if self.fault is None:
            self.fault = event
        self.quick_stop = True
        self.target_state = cia402.SWITCH_ON_DISABLED

    @property
    def following(self) -> bool:
        """Whether this cycle's command came from the setpoints (all enabled, no stop, not homing)."""
        return (self.target_state == cia402.OPERATION_ENABLED and self.all_enabled and not self.quick_stop
                and self.homing_axis is None)

    @property
    def fault_cleared(self) -> bool:
        return self.fault is None and not self.resetting

    @property
    def all_enabled(self) -> bool:
        return all(s == cia402.OPERATION_ENABLED for s in self.states)

    # ---------------------------------------------------------------- one cycle
    def step(self, fb: Feedback, sample: Sample | None, events: list[BusEvent],
             heartbeat_ages_s: list[float], elapsed_s: float | None = None) -> CycleOutput:
        """One cycle. `elapsed_s` since the previous cycle widens the step bound after a late
        cycle (up to MAX_STEP_SCALE periods): the setpoints moved on with the clock meanwhile."""
        self.step_scale = 1.0 if elapsed_s is None else min(max(elapsed_s / self.dt, 1.0), MAX_STEP_SCALE)
        faults: list[FaultEvent] = []
        self._measure(fb, faults)
        self._watch(events, heartbeat_ages_s, faults)
        self._watch_homing()
        self._watch_enable(faults)
        if (self.resetting and not self.reconfiguring
                and not any(s in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE) for s in self.states)):
            self.resetting = False
            if not any(f.severity in ("error", "fatal") for f in faults):   # raised during the reset: stays latched
                self.fault = None
        if self.following:
            self._follow(sample, faults)
        else:
            self._track_measured()
        return CycleOutput(self._controlwords(), self._targets(fb), self._velocity_offsets(), self.measured.tolist(),
                           self.measured_velocity.tolist(),
                           [codecs.per_mille_to_torque(a, t) for a, t in zip(self.axes, fb.torque)],
                           list(self.states), faults)

    def _measure(self, fb: Feedback, faults: list[FaultEvent]) -> None:
        for i, axis in enumerate(self.axes):
            if not fb.received[i]:
                self.missed[i] += 1
                limit = self.config.cycle.tpdo_missed_limit
                if self.missed[i] >= limit:
                    self.states[i] = cia402.NOT_READY      # silent: not known to be anything else
                if self.missed[i] == limit:
                    self._trip(FaultEvent("tpdo_timeout", axis.name, f"{axis.name}: no TPDO for "
                                          f"{limit} cycles (drive silent or bus down)"), faults)
                continue
            self.missed[i] = 0
            position = codecs.counts_to_position(axis, fb.position[i])
            if fb.velocity[i] is not None:
                self.measured_velocity[i] = codecs.counts_to_velocity(axis, fb.velocity[i])
            else:
                # Over the time that really passed: after a late cycle the drive moved on meanwhile.
                self.measured_velocity[i] = (position - self.measured[i]) / (self.dt * self.step_scale)
            self.measured[i] = position
            self.statuswords[i] = fb.statusword[i]
            state = cia402.state_from_statusword(fb.statusword[i])
            if state == cia402.FAULT and self.states[i] != cia402.FAULT and not self.resetting:
                self._trip(FaultEvent("drive_fault", axis.name, f"{axis.name}: drive reports FAULT "
                                      f"(statusword 0x{fb.statusword[i]:04X})"), faults)
            self.states[i] = state

    def _watch(self, events: list[BusEvent], ages: list[float], faults: list[FaultEvent]) -> None:
        timeout = self.config.cycle.heartbeat_timeout_ms / 1000.0
        for i, (axis, age) in enumerate(zip(self.axes, ages)):
            lost = age > timeout
            if lost and not self.heartbeat_lost[i]:          # report the loss once, not every cycle
                self._trip(FaultEvent("heartbeat_lost", axis.name, f"{axis.name}: no heartbeat for "
                                      f"{age * 1000:.0f} ms (timeout {timeout * 1000:.0f} ms)"), faults)
            self.heartbeat_lost[i] = lost
        for ev in events:
            self._bus_event(ev, faults)

    def _track_measured(self) -> None:
        self.command = self.measured.copy()
        self.command_velocity[:] = 0.0
        self.command_acceleration[:] = 0.0
        self.stream_active, self.stale_cycles, self.hold = False, 0, None
        self.following_since.clear()
        for pid in self.pids.values():
            pid.reset()

    def _follow(self, sample: Sample | None, faults: list[FaultEvent]) -> None:
        """The next command: the interpolated setpoint, or a hold when the setpoints ran out."""
        c = self.config.cycle
        if sample is not None and sample.status == "ok":
            position, velocity = np.asarray(sample.position), np.asarray(sample.velocity)
            self.stream_active, self.stale_cycles, self.hold = True, 0, None
        elif self.stream_active and sample is not None and sample.status == "stale":
            self.stale_cycles += 1
            # A stream that ended at rest (its last setpoint had zero velocity) is simply held;
            # one that ran out mid-motion is stopped by a jerk-limited hold, then a quick stop.
            ended_at_rest = self.hold is None and bool(np.all(np.abs(self.command_velocity) <= self.max_acceleration * self.dt))
            if ended_at_rest:
                position, velocity = np.asarray(sample.position), np.zeros_like(self.command)
            elif self.stale_cycles >= c.stale_stop_cycles:
                self._trip(FaultEvent("stale_setpoints", None, f"no setpoint for {self.stale_cycles} cycles "
                                      f"({self.stale_cycles * self.dt * 1000:.0f} ms); quick stop"), faults)
                return
            elif self.stale_cycles < c.stale_hold_cycles:   # a late message: carry on at the last velocity
                position, velocity = self.command + self.command_velocity * self.dt, self.command_velocity
            else:                                          # ran out mid-motion: a jerk-limited hold
                if self.hold is None:
                    self.hold = JerkLimitedHold(self.command, self.command_velocity, self.command_acceleration,
                                                self.max_acceleration, self.max_jerk)
                state = self.hold.step(self.dt)
                position, velocity = state.position, state.velocity
        else:                                               # no stream yet, or ahead of it: stand still
            position, velocity = self.command, np.zeros_like(self.command)
        violation = self.guard.check(list(position), list(self.command), self.step_scale)
        if violation is not None:
            self._trip(FaultEvent(violation.code, violation.joint, violation.message), faults)
            return
        self.command_acceleration = (velocity - self.command_velocity) / self.dt
        self.command, self.command_velocity = np.array(position, dtype=float), np.array(velocity, dtype=float)
        self._watch_following(faults)

    def _watch_following(self, faults: list[FaultEvent]) -> None:
        for i in self.pids:
            axis = self.axes[i]
            error = float(self.command[i] - self.measured[i])
            if abs(error) <= axis.following_error:
                self.following_since.pop(i, None)
                continue
            beyond = self.following_since.get(i, 0.0) + self.dt * self.step_scale
            self.following_since[i] = beyond
            if beyond >= FOLLOWING_ERROR_TIME_S:
                self.following_since.clear()
                self._trip(FaultEvent("following_error", axis.name, f"{axis.name}: {error * 1000:+.1f} mm from "
                                      f"its command (window {axis.following_error * 1000:g} mm) for "
                                      f"{beyond * 1000:.0f} ms"), faults)
                return

    def _targets(self, fb: Feedback) -> list[int]:
        out = []
        enabled = self.following
        for i, axis in enumerate(self.axes):
            if axis.mode == "csv":
                v = 0.0
                if enabled:
                    v = self.pids[i].update(self.command[i], self.command_velocity[i], self.measured[i],
                                            None if fb.velocity[i] is None else self.measured_velocity[i],
                                            self.dt * self.step_scale)
                out.append(codecs.velocity_to_counts(axis, v))
            else:
                out.append(codecs.position_to_counts(axis, self.command[i]))
        return out

    def _velocity_offsets(self) -> list[int | None]:
        """The command velocity as the drive's feed-forward (0x60B1), where it is mapped."""
        if not self.config.cycle.velocity_offset:
            return [None] * len(self.axes)
        return [codecs.velocity_to_counts(a, v) if a.mode == "csp" else None
                for a, v in zip(self.axes, self.command_velocity)]

    def _quick_stop_controlword(self, i: int, state: str) -> int:
        """Quick stop; once stopped in QUICK STOP ACTIVE (0x605A 5-8 stay there) a disable
        request sends disable voltage (transition 12)."""
        self.quick_stop_cycles[i] = self.quick_stop_cycles[i] + 1 if state == cia402.QUICK_STOP_ACTIVE else 0
        stopped = (self.statuswords[i] & cia402.SW_TARGET_REACHED
                   or self.quick_stop_cycles[i] * self.dt >= QUICK_STOP_DISABLE_TIMEOUT_S)
        if self.disable_requested and state == cia402.QUICK_STOP_ACTIVE and stopped:
            return int(cia402.Command.DISABLE_VOLTAGE)
        return int(cia402.Command.QUICK_STOP)

    def _controlwords(self) -> list[int]:
        out = []
        for i, state in enumerate(self.states):
            if self.resetting:
                # In FAULT: alternate bit 7 so every other cycle is a rising edge; the drive
                # may still be braking (FAULT REACTION ACTIVE) when the reset is asked for.
                cw = int(cia402.Command.FAULT_RESET) if state == cia402.FAULT and not self.previous_cw[i] & 0x80 else 0
            elif self.quick_stop and state in (cia402.OPERATION_ENABLED, cia402.QUICK_STOP_ACTIVE):
                cw = self._quick_stop_controlword(i, state)
            elif i == self.homing_axis and state == cia402.OPERATION_ENABLED:
                # Bit 4 low for one cycle, then high: the rising edge starts the homing run.
                cw = int(cia402.Command.ENABLE_OPERATION) | (cia402.CW_HOMING_START if self.homing_cycles else 0)
                self.homing_cycles += 1
            else:
                step = cia402.controlword_towards(state, self.target_state)
                if step is None:
                    hold = self.target_state == cia402.OPERATION_ENABLED and state == cia402.OPERATION_ENABLED
                    step = int(cia402.Command.ENABLE_OPERATION) if hold else int(cia402.Command.DISABLE_VOLTAGE)
                cw = step
            out.append(cw)
        self.previous_cw = out
        return out
