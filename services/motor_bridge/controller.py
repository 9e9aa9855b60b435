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
#: Homing: the drive must show the run in progress (statusword bits 13/12/10 = 0/0/0) within
#: this after the start edge, or, for the current-position methods that finish at once, have
#: set its position to the home offset; else the run failed (a drive still in another mode
#: shows bits 12 and 10 set, which would read as "attained").
HOMING_START_TIMEOUT_S = 1.0
CURRENT_POSITION_METHODS = (35, 37)
HOMING_BITS = cia402.SW_MODE_13 | cia402.SW_MODE_12 | cia402.SW_TARGET_REACHED
#: disable from QUICK STOP ACTIVE waits for the stop (bit 10) this long, then disables anyway.
QUICK_STOP_DISABLE_TIMEOUT_S = 2.0
#: An enable that leaves a drive in READY TO SWITCH ON / SWITCHED ON this long without
#: statusword bit 4 (voltage enabled) is reported: no DC-link voltage.
ENABLE_STALL_S = 0.5


@dataclass(frozen=True)
class FaultEvent:
    code: str
    axis: str | None
    message: str
    severity: str = "error"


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


class BridgeController:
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
        self.disable_requested = what == "disable"
        if what == "enable":
            if self.fault is not None:
                raise RuntimeError(f"latched fault {self.fault.code}: {self.fault.message}; send fault_reset first")
            self.quick_stop = False
            self.enable_cycles = [0] * len(self.axes)
            self.target_state = cia402.OPERATION_ENABLED
        elif what == "disable":
            self.target_state = cia402.SWITCH_ON_DISABLED
        elif what == "quick_stop":
            self.quick_stop = True
            self.target_state = cia402.SWITCH_ON_DISABLED
        elif what == "fault_reset":
            self.resetting, self.quick_stop = True, False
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

    def homed(self, i: int) -> bool | None:
        """Axis i's homing outcome from its statusword: True attained, False error (or never
        seen homing, see HOMING_START_TIMEOUT_S), None running. The mode must have been
        switched first (DriveStartup.set_mode waits for 0x6061 = 6)."""
        if self.homing_axis != i or self.homing_cycles < 3:     # bit 12 of the previous run may linger
            return None
        sw = self.statuswords[i]
        if sw & cia402.SW_MODE_13:
            return False
        attained = sw & cia402.SW_MODE_12 and sw & cia402.SW_TARGET_REACHED
        if attained and (self.homing_progress or self._home_set(i)):
            return True
        if not self.homing_progress and self.homing_cycles * self.dt > HOMING_START_TIMEOUT_S:
            return False
        return None

    def _home_set(self, i: int) -> bool:
        """A current-position method done at once: the position now reads the home offset."""
        axis = self.axes[i]
        if axis.homing_method not in CURRENT_POSITION_METHODS:
            return False
        return abs(codecs.position_to_counts(axis, self.measured[i]) - codecs.position_to_counts(axis, axis.home_position)) <= 1

    def homing_report(self, i: int) -> str:
        """Why axis i's homing is not trusted: the bits seen since the start edge."""
        seen = ", ".join(self.homing_seen) or "none"
        return (f"{self.names[i]}: statusword 0x{self.statuswords[i]:04X}; bits 13/12/10 seen since the start edge: "
                f"{seen}; homing in progress (0/0/0) {'seen' if self.homing_progress else 'never seen'}")

    def _watch_homing(self) -> None:
        i = self.homing_axis
        if i is None or self.homing_cycles < 2:
            return
        bits = self.statuswords[i] & HOMING_BITS
        pattern = "/".join("1" if bits & b else "0" for b in (cia402.SW_MODE_13, cia402.SW_MODE_12, cia402.SW_TARGET_REACHED))
        if not self.homing_seen or self.homing_seen[-1] != pattern:
            self.homing_seen.append(pattern)
        self.homing_progress |= bits == 0

    def enable_blocker(self) -> str:
        """Why an enable does not complete, from the statuswords ("" when nothing is known)."""
        out = []
        for name, state, sw in zip(self.names, self.states, self.statuswords):
            if state in (cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON) and not sw & cia402.SW_VOLTAGE_ENABLED:
                out.append(f"{name}: {state}, statusword 0x{sw:04X} bit 4 (voltage enabled) clear: no DC-link "
                           f"voltage (mains, STO or the e-stop chain)")
            elif state in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE, cia402.NOT_READY):
                out.append(f"{name}: {state} (statusword 0x{sw:04X})")
        return "; ".join(out)

    def _watch_enable(self, faults: list[FaultEvent]) -> None:
        if self.target_state != cia402.OPERATION_ENABLED:
            return
        for i, (state, sw) in enumerate(zip(self.states, self.statuswords)):
            stalled = state in (cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON) and not sw & cia402.SW_VOLTAGE_ENABLED
            self.enable_cycles[i] = self.enable_cycles[i] + 1 if stalled else 0
            if self.enable_cycles[i] == max(1, round(ENABLE_STALL_S / self.dt)):
                faults.append(FaultEvent("dc_link_off", self.names[i], f"{self.names[i]}: enable stalls in {state}, "
                                         f"statusword 0x{sw:04X} bit 4 (voltage enabled) clear: no DC-link voltage",
                                         "warning"))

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

    def _bus_event(self, ev: BusEvent, faults: list[FaultEvent]) -> None:
        """EMCY by class (cycle.emcy_warning_codes: a warning; every other code an error, whose
        drive faults by itself, shown by its statusword), each class with its reaction; reboots."""
        c = self.config.cycle
        if ev.kind == "emcy" and ev.code == 0:
            return                                   # EMCY reset: the drive's error cleared
        if ev.kind == "reconfigured":
            self.reconfiguring.discard(ev.axis)
            faults.append(FaultEvent("drive_reconfigured", ev.axis, ev.message, "info"))
            return
        if ev.kind == "rebooted":
            self.reconfiguring.add(ev.axis)
            self._trip(FaultEvent("drive_rebooted", ev.axis, ev.message), faults)
            return
        event = FaultEvent(ev.kind, ev.axis, f"{ev.axis or 'bus'}: {ev.message} (0x{ev.code:04X})")
        reaction = c.emcy_reaction
        if ev.kind == "emcy" and ev.code in c.emcy_warning_codes:
            reaction = c.emcy_warning_reaction
            event = FaultEvent(ev.kind, ev.axis, event.message + ", a warning", "warning")
        if ev.kind == "emcy" and reaction == "none":
            faults.append(FaultEvent(ev.kind, ev.axis, event.message, "warning"))
        elif ev.kind == "emcy" and reaction == "disable":
            faults.append(event)
            self.fault = self.fault or event
            self.target_state = cia402.SWITCH_ON_DISABLED
        else:
            self._trip(event, faults)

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
