"""The simulated drive's CiA 402 state machine: controlword transitions, quick stop per 0x605A,
faults and their EMCY, communication loss per 0x6007, and the faults a test can inject.

`SimDrive` (drive.py) adds what a cycle does in each mode (CSP, CSV, homing) and the actual
values; this class calls its `_update_actuals` whenever the state changes outside a cycle.
"""

from __future__ import annotations

import logging

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.cia402 import (
    FAULT,
    FAULT_REACTION_ACTIVE,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    SWITCH_ON_DISABLED,
    SWITCHED_ON,
    Mode,
)
from services.motor_bridge.sim import units
from services.motor_bridge.sim.dictionary import ABORT_CONNECTION
from services.motor_bridge.sim.slave import CanopenSlave

log = logging.getLogger("motor_bridge.sim.drive")

EMCY_FOLLOWING_ERROR = 0x8611
EMCY_BUS_OFF_RECOVERED = 0x8140
EMCY_COMMUNICATION = 0x8100  # CiA 301: communication error (SYNC stopped, NMT stopped)
TARGET_VELOCITY_WINDOW = 1000  # increments/s: statusword bit 10 in QUICK STOP ACTIVE, homing
POWERED = (OPERATION_ENABLED, QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE)
STAY_IN_QUICK_STOP = range(5, 9)  # 0x605A 5-8: stop, then stay in QUICK STOP ACTIVE
ABORT_OPTIONS = frozenset(range(0, 4))
QUICK_STOP_OPTIONS = frozenset(range(0, 9))

CW, MODE, TARGET_POS, TARGET_VEL, VEL_OFFSET = (
    (i, 0)
    for i in (
        cia402.CONTROLWORD,
        cia402.MODES_OF_OPERATION,
        cia402.TARGET_POSITION,
        cia402.TARGET_VELOCITY,
        cia402.VELOCITY_OFFSET,
    )
)
QS_OPTION, DISPLAY = (cia402.QUICK_STOP_OPTION, 0), (cia402.MODES_DISPLAY, 0)


def error_register_for(code: int) -> int:
    """0x1001 bits: 0 generic, 1 current, 2 voltage, 3 temperature, 4 communication, 5 profile."""
    bits = 0x01
    bits |= {0x2: 0x02, 0x3: 0x04, 0x4: 0x08}.get(code >> 12, 0)
    if code & 0xFF00 in (0x8100, 0x8200):
        bits |= 0x10
    if code & 0xFF00 in (0x8600, 0x8400):
        bits |= 0x20
    return bits


class DriveStateMachine(CanopenSlave):
    """The 402 state machine of a simulated drive; the subclass steps the axis."""

    def _update_actuals(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------ communication loss
    def _sync_lost(self) -> None:
        if self.state == OPERATION_ENABLED:
            log.info(
                "%s: no SYNC for %.0f ms: communication lost, quick stop",
                self.name,
                self.sync_watchdog_s * 1e3,
            )
            self._enter_quick_stop()  # the sim's SYNC watchdog always quick-stops
            self.send_emcy(EMCY_COMMUNICATION, error_register_for(EMCY_COMMUNICATION))
            self._update_actuals()

    def _communication_lost(self, code: int, what: str) -> None:
        """0x6007: 0 nothing, 1 fault, 2 disable voltage, 3 quick stop; while OPERATION ENABLED."""
        option = self.values[(ABORT_CONNECTION, 0)]
        acting = self.state == OPERATION_ENABLED and option != 0
        if acting:
            log.info("%s: %s lost: abort connection option %d", self.name, what, option)
        if acting and option == 1:
            self._fault(code or EMCY_COMMUNICATION)
            return
        if code:  # reported, not latched: the drive is not faulted
            self.send_emcy(code, error_register_for(code))
        if acting and option == 2:
            self.state = SWITCH_ON_DISABLED
        elif acting and option == 3:
            self._enter_quick_stop()
        self._update_actuals()

    # ------------------------------------------------------------ the 402 state machine
    def _apply_controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        old = self.state
        new = cia402.next_state(old, cw, prev)
        option = self.values[QS_OPTION]
        if (
            old == QUICK_STOP_ACTIVE
            and option in STAY_IN_QUICK_STOP
            and cia402.command_of(cw) is cia402.Command.ENABLE_OPERATION
        ):
            new = OPERATION_ENABLED  # transition 16
        if new == SWITCHED_ON and old != SWITCHED_ON and not self.dc_link:
            new = old  # transition 3 needs the DC link
        if old == FAULT and new != FAULT:
            self._clear_fault()
        if new == QUICK_STOP_ACTIVE and old != new:
            self._enter_quick_stop()
        else:
            self.state = new
        if new != old:
            self.clock.poke()
        if self.values[DISPLAY] == Mode.HOMING:
            self._homing_control(cw, prev, old)

    def _homing_control(self, cw: int, prev: int, old: str) -> None:
        start, new = cw & cia402.CW_HOMING_START, self.state
        if (
            new == OPERATION_ENABLED
            and start
            and not (prev & cia402.CW_HOMING_START and old == new)
        ):
            v, upu = self.values, self.user_per_unit
            self.homing.start(
                v[(cia402.HOMING_METHOD, 0)],
                v[(cia402.HOMING_SPEEDS, 1)] / upu,
                v[(cia402.HOMING_SPEEDS, 2)] / upu,
                v[(cia402.HOMING_ACCELERATION, 0)] / upu,
                velocity=0.0,
            )
        elif self.homing.active and (not start or cw & 0x100 or new != OPERATION_ENABLED):
            self.homing.interrupt()  # start bit dropped, halt, or left OPERATION ENABLED

    def _enter_quick_stop(self) -> None:
        """Quick stop per 0x605A: 0 disable at once; 1/5 slow-down ramp, 2/6 quick-stop ramp,
        3/7 current limit, 4/8 voltage limit (here: the current limit too); 5-8 stay there."""
        option = self.values[QS_OPTION]
        if option == 0:
            self.state = SWITCH_ON_DISABLED
            return
        self.state = QUICK_STOP_ACTIVE
        self.physics.quick_stop_decel = {1: self._slow_decel, 2: self._quick_decel}.get(
            (option - 1) % 4 + 1, self._limit_decel
        )
        self.homing.interrupt()

    def _fault(self, code: int) -> None:
        self.error_code, self.error_register = code, error_register_for(code)
        self._following_error |= code == EMCY_FOLLOWING_ERROR
        units.push_history(self.values, code)
        if self.state not in (FAULT, FAULT_REACTION_ACTIVE):
            powered = self.state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE)
            self.state = FAULT_REACTION_ACTIVE if powered else FAULT
            self.physics.quick_stop_decel = self._quick_decel  # fault reaction: quick-stop ramp
            self.homing.interrupt()
            log.info("%s: fault 0x%04X", self.name, code)
        self.send_emcy(code)
        self._update_actuals()

    def _clear_fault(self) -> None:
        had_error = self.error_code != 0
        self.error_code = self.error_register = 0
        self._following_error = self._following_error_pending = False
        if had_error:
            self.send_emcy(0)  # EMCY "error reset"

    # ------------------------------------------------------------ fault injection
    def inject_emcy(self, code: int) -> None:
        """A drive error with this CiA error code: fault reaction, FAULT, EMCY."""
        with self._lock:
            self._fault(code)

    def inject_following_error(self) -> None:
        """Trip the following-error monitor (0x8611) at the next cycle in OPERATION ENABLED."""
        with self._lock:
            self._following_error_pending = True

    def freeze_encoder(self, frozen: bool = True) -> None:
        """0x6064 stops updating (0x606C reads 0); the motor keeps obeying the drive's loop."""
        with self._lock:
            self._frozen = frozen
            self._update_actuals()

    def set_dc_link(self, up: bool) -> None:
        """Main power on or off: statusword bit 4; without it the drive does not switch on, and
        losing it while powered is a fault (0x3220 DC link under-voltage)."""
        with self._lock:
            self.dc_link = up
            if not up and self.state in (SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
                self._fault(0x3220)
            self._update_actuals()

    def bus_off(self, fault: bool = True) -> None:
        """Silent until `recover()`. With `fault` the drive reacts as to a lost bus: fault
        0x8140, whose EMCY goes out on recovery."""
        with self._lock:
            super().bus_off()
            if fault:
                self._fault(EMCY_BUS_OFF_RECOVERED)
