"""The controller's checks of what the drives report, per CiA 402 (issue 12): EMCY classes and
reboots, homing outcomes that can be trusted, and why an enable stalls (the DC link). A mixin
of `DriveLifecycle`, pure like it: statuswords and events in, decisions and FaultEvents out.
"""

from __future__ import annotations

import numpy as np

from services.motor_bridge.config import AxisConfig, BridgeConfig
from services.motor_bridge.core.types import BusEvent, FaultEvent
from services.motor_bridge.protocol import cia402, codecs

#: Homing: the drive must show the run in progress (statusword bits 13/12/10 = 0/0/0) within
#: this after the start edge, or, for the current-position methods that finish at once, have
#: set its position to the home offset; else the run failed (a drive still in another mode
#: shows bits 12 and 10 set, which would read as "attained").
HOMING_START_TIMEOUT_S = 1.0
CURRENT_POSITION_METHODS = (35, 37)
HOMING_BITS = cia402.SW_MODE_13 | cia402.SW_MODE_12 | cia402.SW_TARGET_REACHED
#: An enable that leaves a drive in READY TO SWITCH ON / SWITCHED ON this long without
#: statusword bit 4 (voltage enabled) is reported: no DC-link voltage.
ENABLE_STALL_S = 0.5


class DriveChecks:
    """A mixin of DriveLifecycle, which holds this state (declared here for the type checker)."""

    config: BridgeConfig
    axes: list[AxisConfig]
    names: list[str]
    dt: float
    statuswords: list[int]
    states: list[str]
    measured: np.ndarray
    homing_axis: int | None
    homing_cycles: int
    homing_seen: list[str]
    homing_progress: bool
    enable_cycles: list[int]
    reconfiguring: set[str]
    target_state: str
    fault: FaultEvent | None

    def _trip(self, event: FaultEvent, faults: list[FaultEvent]) -> None:
        raise NotImplementedError  # DriveLifecycle.trip

    def homed(self, i: int) -> bool | None:
        """Axis i's homing outcome from its statusword: True attained, False error (or never
        seen homing, see HOMING_START_TIMEOUT_S), None running. The mode must have been
        switched first (DriveStartup.set_mode waits for 0x6061 = 6)."""
        if self.homing_axis != i or self.homing_cycles < 3:  # bit 12 of the previous run may linger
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
        return (
            abs(
                codecs.position_to_counts(axis, self.measured[i])
                - codecs.position_to_counts(axis, axis.home_position)
            )
            <= 1
        )

    def homing_report(self, i: int) -> str:
        """Why axis i's homing is not trusted: the bits seen since the start edge."""
        seen = ", ".join(self.homing_seen) or "none"
        return (
            f"{self.names[i]}: statusword 0x{self.statuswords[i]:04X}; bits 13/12/10 seen since "
            "the start edge: "
            f"{seen}; homing in progress (0/0/0) {'seen' if self.homing_progress else 'never seen'}"
        )

    def _watch_homing(self) -> None:
        i = self.homing_axis
        if i is None or self.homing_cycles < 2:
            return
        bits = self.statuswords[i] & HOMING_BITS
        pattern = "/".join(
            "1" if bits & b else "0"
            for b in (cia402.SW_MODE_13, cia402.SW_MODE_12, cia402.SW_TARGET_REACHED)
        )
        if not self.homing_seen or self.homing_seen[-1] != pattern:
            self.homing_seen.append(pattern)
        self.homing_progress |= bits == 0

    def enable_blocker(self) -> str:
        """Why an enable does not complete, from the statuswords ("" when nothing is known)."""
        out = []
        for name, state, sw in zip(self.names, self.states, self.statuswords):
            if (
                state in (cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON)
                and not sw & cia402.SW_VOLTAGE_ENABLED
            ):
                out.append(
                    f"{name}: {state}, statusword 0x{sw:04X} bit 4 (voltage enabled) clear: no "
                    "DC-link "
                    f"voltage (mains, STO or the e-stop chain)"
                )
            elif state in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE, cia402.NOT_READY):
                out.append(f"{name}: {state} (statusword 0x{sw:04X})")
        return "; ".join(out)

    def _watch_enable(self, faults: list[FaultEvent]) -> None:
        if self.target_state != cia402.OPERATION_ENABLED:
            return
        for i, (state, sw) in enumerate(zip(self.states, self.statuswords)):
            stalled = (
                state in (cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON)
                and not sw & cia402.SW_VOLTAGE_ENABLED
            )
            self.enable_cycles[i] = self.enable_cycles[i] + 1 if stalled else 0
            if self.enable_cycles[i] == max(1, round(ENABLE_STALL_S / self.dt)):
                faults.append(
                    FaultEvent(
                        "dc_link_off",
                        self.names[i],
                        f"{self.names[i]}: enable stalls in {state}, "
                        f"statusword 0x{sw:04X} bit 4 (voltage enabled) clear: no DC-link voltage",
                        "warning",
                    )
                )

    def _bus_event(self, ev: BusEvent, faults: list[FaultEvent]) -> None:
        """EMCY by class (cycle.emcy_warning_codes: a warning; every other code an error, whose
        drive faults by itself, shown by its statusword), each class with its reaction; reboots."""
        c = self.config.cycle
        if ev.kind == "emcy" and ev.code == 0:
            return  # EMCY reset: the drive's error cleared
        if ev.kind == "reconfigured":
            self.reconfiguring.discard(ev.axis)
            faults.append(FaultEvent("drive_reconfigured", ev.axis, ev.message, "info"))
            return
        if ev.kind == "rebooted":
            self.reconfiguring.add(ev.axis or "")  # a reboot always names its axis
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
