"""The drives' lifecycle, pure (no bus, no clock, no network): what the drives reported, the
operator's requests and the bus events in; the state of every drive, the latched fault and the
controlwords of the next RPDOs out.

Per axis it follows CiA 402 without blocking: each cycle sends the one controlword that moves a
drive a step towards its target state. Requests: enable, disable, quick_stop, fault_reset,
home:<axis>, home_done and trip:<code>:<message> (a stop of the bridge's own, latched).
"""

from __future__ import annotations

import numpy as np

from services.motor_bridge.config import BridgeConfig
from services.motor_bridge.core.drive_checks import DriveChecks
from services.motor_bridge.core.types import BusEvent, FaultEvent, Feedback
from services.motor_bridge.protocol import cia402, codecs

REQUESTS = ("enable", "disable", "quick_stop", "fault_reset")
#: disable from QUICK STOP ACTIVE waits for the stop (bit 10) this long, then disables anyway.
QUICK_STOP_DISABLE_TIMEOUT_S = 2.0


class DriveLifecycle(DriveChecks):
    def __init__(self, config: BridgeConfig, initial_counts: list[int]):
        self.config = config
        self.axes = list(config.axes.values())
        self.names = [a.name for a in self.axes]
        self.dt = config.cycle.period_s
        n = len(self.axes)
        self.measured = np.array(
            [codecs.counts_to_position(a, c) for a, c in zip(self.axes, initial_counts)]
        )
        self.measured_velocity = np.zeros(n)
        self.states = [cia402.SWITCH_ON_DISABLED] * n
        self.statuswords = [0] * n
        self.target_state = cia402.SWITCH_ON_DISABLED
        self.quick_stop = False
        self.disable_requested = False
        self.fault: FaultEvent | None = None
        self.resetting = False  # fault reset under way: edges on bit 7 until no drive is in FAULT
        self.previous_cw = [0] * n
        self.missed = [0] * n
        self.heartbeat_lost = [False] * n
        self.quick_stop_cycles = [0] * n
        self.enable_cycles = [0] * n  # cycles short of OPERATION ENABLED while enabling
        self.reconfiguring: set[str] = set()  # axes re-configuring after a reboot
        self.homing_axis: int | None = (
            None  # the axis in homing mode (switched by the loop over SDO)
        )
        self.homing_cycles = 0
        self.homing_seen: list[str] = []  # statusword bits 13/12/10 seen since the start edge
        self.homing_progress = False

    # ---------------------------------------------------------------- requests
    def request(self, what: str) -> None:
        """Takes effect over the next cycles; raises RuntimeError when refused now."""
        if what.startswith("home:"):
            if not self.all_enabled or self.fault is not None:
                raise RuntimeError(
                    "homing needs every drive OPERATION ENABLED and no latched fault"
                )
            self.homing_axis, self.homing_cycles = int(what.split(":")[1]), 0
            self.homing_seen, self.homing_progress = [], False
        elif what == "home_done":
            self.homing_axis = None
        elif what.startswith(
            "trip:"
        ):  # trip:<code>:<message>, the bridge's own stop: latched until a reset
            code, _, message = what[len("trip:") :].partition(":")
            self.stop(FaultEvent(code, None, message), [])
        else:
            self._drive_request(what)

    def _drive_request(self, what: str) -> None:
        if what in ("disable", "quick_stop", "fault_reset"):
            self.homing_axis = None  # a stop ends a homing run; it never resumes by itself
        if what == "enable":
            if self.fault is not None:
                raise RuntimeError(
                    f"latched fault {self.fault.code}: {self.fault.message}; send fault_reset first"
                )
            self.quick_stop = self.disable_requested = False
            self.enable_cycles = [0] * len(self.axes)
            self.target_state = cia402.OPERATION_ENABLED
        elif what == "disable":
            self.disable_requested = True  # out of QUICK STOP ACTIVE too, once stopped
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

    def trip(self, event: FaultEvent, faults: list[FaultEvent]) -> None:
        """A fault of the bridge's own: reported, latched (the first one), quick stop."""
        faults.append(event)
        if self.fault is None:
            self.fault = event
        self.quick_stop = True
        self.target_state = cia402.SWITCH_ON_DISABLED

    _trip = trip  # DriveChecks' name for it

    def stop(self, event: FaultEvent, faults: list[FaultEvent]) -> None:
        """A stop of the bridge's own from outside the drives (a lost service): it also ends a
        homing run, which never resumes by itself."""
        self.homing_axis = None
        self.trip(event, faults)

    @property
    def following(self) -> bool:
        """Whether the command comes from the setpoints (all enabled, no stop, not homing)."""
        return (
            self.target_state == cia402.OPERATION_ENABLED
            and self.all_enabled
            and not self.quick_stop
            and self.homing_axis is None
        )

    @property
    def enabled(self) -> bool:
        """Any drive enabled, or asked to be: the arm may move."""
        return self.target_state == cia402.OPERATION_ENABLED or any(
            s == cia402.OPERATION_ENABLED for s in self.states
        )

    @property
    def fault_cleared(self) -> bool:
        return self.fault is None and not self.resetting

    @property
    def all_enabled(self) -> bool:
        return all(s == cia402.OPERATION_ENABLED for s in self.states)

    # ---------------------------------------------------------------- one cycle
    def observe(
        self,
        fb: Feedback,
        events: list[BusEvent],
        heartbeat_ages_s: list[float],
        step_scale: float,
        faults: list[FaultEvent],
    ) -> None:
        """This cycle's feedback, heartbeats and bus events; faults found are appended."""
        self._measure(fb, step_scale, faults)
        self._watch(events, heartbeat_ages_s, faults)
        self._watch_homing()
        self._watch_enable(faults)
        if (
            self.resetting
            and not self.reconfiguring
            and not any(s in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE) for s in self.states)
        ):
            self.resetting = False
            if not any(
                f.severity in ("error", "fatal") for f in faults
            ):  # raised during the reset: stays latched
                self.fault = None

    def _measure(self, fb: Feedback, step_scale: float, faults: list[FaultEvent]) -> None:
        for i, axis in enumerate(self.axes):
            if not fb.received[i]:
                self.missed[i] += 1
                limit = self.config.cycle.tpdo_missed_limit
                if self.missed[i] >= limit:
                    self.states[i] = cia402.NOT_READY  # silent: not known to be anything else
                if self.missed[i] == limit:
                    self.trip(
                        FaultEvent(
                            "tpdo_timeout",
                            axis.name,
                            f"{axis.name}: no TPDO for {limit} cycles (drive silent or bus down)",
                        ),
                        faults,
                    )
                continue
            self.missed[i] = 0
            position = codecs.counts_to_position(axis, fb.position[i])
            velocity = fb.velocity[i]
            if velocity is not None:
                self.measured_velocity[i] = codecs.counts_to_velocity(axis, velocity)
            else:
                # Over the time that really passed: after a late cycle the drive moved on meanwhile.
                self.measured_velocity[i] = (position - self.measured[i]) / (self.dt * step_scale)
            self.measured[i] = position
            self.statuswords[i] = fb.statusword[i]
            state = cia402.state_from_statusword(fb.statusword[i])
            if state == cia402.FAULT and self.states[i] != cia402.FAULT and not self.resetting:
                self.trip(
                    FaultEvent(
                        "drive_fault",
                        axis.name,
                        f"{axis.name}: drive reports FAULT (statusword 0x{fb.statusword[i]:04X})",
                    ),
                    faults,
                )
            self.states[i] = state

    def _watch(self, events: list[BusEvent], ages: list[float], faults: list[FaultEvent]) -> None:
        timeout = self.config.cycle.heartbeat_timeout_ms / 1000.0
        for i, (axis, age) in enumerate(zip(self.axes, ages)):
            lost = age > timeout
            if lost and not self.heartbeat_lost[i]:  # report the loss once, not every cycle
                self.trip(
                    FaultEvent(
                        "heartbeat_lost",
                        axis.name,
                        f"{axis.name}: no heartbeat for "
                        f"{age * 1000:.0f} ms (timeout {timeout * 1000:.0f} ms)",
                    ),
                    faults,
                )
            self.heartbeat_lost[i] = lost
        for ev in events:
            self._bus_event(ev, faults)

    # ---------------------------------------------------------------- controlwords
    def _quick_stop_controlword(self, i: int, state: str) -> int:
        """Quick stop; once stopped in QUICK STOP ACTIVE (0x605A 5-8 stay there) a disable
        request sends disable voltage (transition 12)."""
        self.quick_stop_cycles[i] = (
            self.quick_stop_cycles[i] + 1 if state == cia402.QUICK_STOP_ACTIVE else 0
        )
        stopped = (
            self.statuswords[i] & cia402.SW_TARGET_REACHED
            or self.quick_stop_cycles[i] * self.dt >= QUICK_STOP_DISABLE_TIMEOUT_S
        )
        if self.disable_requested and state == cia402.QUICK_STOP_ACTIVE and stopped:
            return int(cia402.Command.DISABLE_VOLTAGE)
        return int(cia402.Command.QUICK_STOP)

    def controlwords(self) -> list[int]:
        out = []
        for i, state in enumerate(self.states):
            if self.resetting:
                # In FAULT: alternate bit 7 so every other cycle is a rising edge; the drive
                # may still be braking (FAULT REACTION ACTIVE) when the reset is asked for.
                cw = (
                    int(cia402.Command.FAULT_RESET)
                    if state == cia402.FAULT and not self.previous_cw[i] & 0x80
                    else 0
                )
            elif self.quick_stop and state in (cia402.OPERATION_ENABLED, cia402.QUICK_STOP_ACTIVE):
                cw = self._quick_stop_controlword(i, state)
            elif i == self.homing_axis and state == cia402.OPERATION_ENABLED:
                # Bit 4 low for one cycle, then high: the rising edge starts the homing run.
                cw = int(cia402.Command.ENABLE_OPERATION) | (
                    cia402.CW_HOMING_START if self.homing_cycles else 0
                )
                self.homing_cycles += 1
            else:
                step = cia402.controlword_towards(state, self.target_state)
                if step is None:
                    hold = (
                        self.target_state == cia402.OPERATION_ENABLED
                        and state == cia402.OPERATION_ENABLED
                    )
                    step = (
                        int(cia402.Command.ENABLE_OPERATION)
                        if hold
                        else int(cia402.Command.DISABLE_VOLTAGE)
                    )
                cw = step
            out.append(cw)
        self.previous_cw = out
        return out
