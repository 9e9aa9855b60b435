"""One emulated CiA 402 servo drive: the state machine, CSP/CSV/homing, monitoring and faults.

The CANopen side (NMT, SDO, PDOs as the master mapped them, EMCY, going silent) is
`CanopenSlave`; this class is what happens at every SYNC: latch the RPDO values, run the
controlword through `cia402.next_state`, drive an `AxisPhysics` for one cycle, and refresh the
actual values the TPDOs carry.
"""
from __future__ import annotations

import logging

from services.motor_bridge import cia402
from services.motor_bridge.cia402 import (FAULT, FAULT_REACTION_ACTIVE, OPERATION_ENABLED, QUICK_STOP_ACTIVE,
                                          SWITCH_ON_DISABLED, Mode)
from services.motor_bridge.od import QUICK_STOP_DECELERATION
from services.motor_bridge.sim.homing import SUPPORTED_METHODS, Homing
from services.motor_bridge.sim.physics import AxisPhysics, Drive
from services.motor_bridge.sim.slave import CanopenSlave

log = logging.getLogger("motor_bridge.sim.drive")

EMCY_FOLLOWING_ERROR = 0x8611
EMCY_BUS_OFF_RECOVERED = 0x8140
EMCY_COMMUNICATION = 0x8100       # CiA 301: communication error (here: the SYNC stopped)
TARGET_POSITION_WINDOW = 100      # counts: statusword bit 10 in CSP
TARGET_VELOCITY_WINDOW = 1000     # counts/s: bit 10 in CSV

CW, MODE, TARGET_POS, TARGET_VEL, VEL_OFFSET = ((i, 0) for i in (
    cia402.CONTROLWORD, cia402.MODES_OF_OPERATION, cia402.TARGET_POSITION, cia402.TARGET_VELOCITY,
    cia402.VELOCITY_OFFSET))


def error_register_for(code: int) -> int:
    """0x1001 bits: 0 generic, 1 current, 2 voltage, 3 temperature, 4 communication, 5 profile."""
    bits = 0x01
    bits |= {0x2: 0x02, 0x3: 0x04, 0x4: 0x08}.get(code >> 12, 0)
    if code & 0xFF00 == 0x8100:
        bits |= 0x10
    if code & 0xFF00 in (0x8600, 0x8400):
        bits |= 0x20
    return bits


def _clamp(value: float, bits: int) -> int:
    limit = 1 << (bits - 1)
    return max(-limit, min(limit - 1, round(value)))


class SimDrive(CanopenSlave):
    """A simulated servo drive. `attach(network)`, then `start()` sends the boot-up message."""

    def __init__(self, node_id: int, physics: AxisPhysics, *, cycle_s: float, rated_effort: float,
                 name: str = ""):
        allowed = {MODE: frozenset(int(m) for m in Mode), (cia402.HOMING_METHOD, 0): SUPPORTED_METHODS}
        super().__init__(node_id, allowed, name)
        self.physics, self.cycle_s = physics, cycle_s
        self.counts_per_unit = physics.params.counts_per_unit
        self.per_mille = 1000.0 / rated_effort      # effort (N or N m) -> 0x6077
        self.state = SWITCH_ON_DISABLED
        self.homing = Homing(cycle_s)
        self.error_code = 0
        self._following_error = self._following_error_pending = self._frozen = False
        self._cw_prev = 0
        self._offset = 0                            # counts: position actual - encoder
        self._position = physics.encoder_counts
        self._update_actuals()

    def _reset_application(self) -> None:
        self.state, self._cw_prev, self._offset = SWITCH_ON_DISABLED, 0, 0
        self.homing = Homing(self.cycle_s)
        self.error_code = self.error_register = 0
        self._following_error = self._following_error_pending = False
        self.physics.quick_stop_decel = self.physics.params.quick_stop_decel
        self._update_actuals()

    def _sync_lost(self) -> None:
        if self.state == OPERATION_ENABLED:
            log.info("%s: no SYNC for %.0f ms: communication lost, quick stop", self.name, self.sync_watchdog_s * 1e3)
            self.state = QUICK_STOP_ACTIVE          # 0x6007 abort connection option 3: quick stop
            self.send_emcy(EMCY_COMMUNICATION)

    def _left_operational(self) -> None:
        if self.state == OPERATION_ENABLED:
            self.state = QUICK_STOP_ACTIVE          # lost the cyclic master: stop, as 0x6007 would
        self._update_actuals()

    # ------------------------------------------------------------ PDOs and SDO writes
    def _apply_rpdo(self, decoded: dict) -> None:
        self._store(decoded)
        if CW in decoded:
            self._apply_controlword(decoded[CW])
        self._update_actuals()

    def _store(self, decoded: dict) -> None:
        mode = decoded.get(MODE)
        if mode is not None and mode not in self.objects.allowed[MODE]:
            del decoded[MODE]                      # an unsupported mode from a PDO is ignored
        self.values.update(decoded)
        if mode is not None:
            self._mode_written()

    def _object_written(self, index: int, subindex: int, value: int) -> None:
        if (index, subindex) == CW:
            self._apply_controlword(value)
        elif (index, subindex) == MODE:
            self._mode_written()
        elif index == QUICK_STOP_DECELERATION:
            p = self.physics
            p.quick_stop_decel = value / self.counts_per_unit if value else p.params.quick_stop_decel
        self._update_actuals()

    def _mode_written(self) -> None:
        if self.values[MODE] != Mode.HOMING:
            self.homing.interrupt()

    # ------------------------------------------------------------ the 402 state machine
    def _apply_controlword(self, cw: int) -> None:
        prev, self._cw_prev = self._cw_prev, cw
        old = self.state
        new = cia402.next_state(old, cw, prev)
        if old == FAULT and new != FAULT:
            self._clear_fault()
        if new == QUICK_STOP_ACTIVE and old != new and self.values[(cia402.QUICK_STOP_OPTION, 0)] == 0:
            new = SWITCH_ON_DISABLED               # option 0: disable the drive function at once
        self.state = new
        if self.values[MODE] == Mode.HOMING:
            start = cw & cia402.CW_HOMING_START
            if new == OPERATION_ENABLED and start and not (prev & cia402.CW_HOMING_START and old == new):
                v, cpu = self.values, self.counts_per_unit
                self.homing.start(v[(cia402.HOMING_METHOD, 0)], v[(cia402.HOMING_SPEEDS, 1)] / cpu,
                                  v[(cia402.HOMING_SPEEDS, 2)] / cpu, v[(cia402.HOMING_ACCELERATION, 0)] / cpu,
                                  velocity=0.0)
            elif self.homing.active and (not start or cw & 0x100 or new != OPERATION_ENABLED):
                self.homing.interrupt()            # start bit dropped, halt, or left OPERATION ENABLED

    def _fault(self, code: int) -> None:
        self.error_code, self.error_register = code, error_register_for(code)
        self._following_error |= code == EMCY_FOLLOWING_ERROR
        if self.state not in (FAULT, FAULT_REACTION_ACTIVE):
            powered = self.state in (OPERATION_ENABLED, QUICK_STOP_ACTIVE)
            self.state = FAULT_REACTION_ACTIVE if powered else FAULT
            self.homing.interrupt()
            log.info("%s: fault 0x%04X", self.name, code)
        self.send_emcy(code)
        self._update_actuals()

    def _clear_fault(self) -> None:
        had_error = self.error_code != 0
        self.error_code = self.error_register = 0
        self._following_error = self._following_error_pending = False
        if had_error:
            self.send_emcy(0)                      # EMCY "error reset"

    # ------------------------------------------------------------ one cycle
    def _command(self) -> tuple[Drive, float, float]:
        state, v, cpu = self.state, self.values, self.counts_per_unit
        if state == OPERATION_ENABLED:
            mode = v[MODE]
            if mode == Mode.CSP:
                return Drive.POSITION, (v[TARGET_POS] - self._offset) / cpu, v[VEL_OFFSET] / cpu
            if mode == Mode.CSV:
                return Drive.VELOCITY, (v[TARGET_VEL] + v[VEL_OFFSET]) / cpu, 0.0
            velocity, home_now = self.homing.step(self.physics.home_switch_active, self.physics.stopped)
            if home_now:
                self._offset = v[(cia402.HOME_OFFSET, 0)] - self.physics.encoder_counts
                log.info("%s: homed (method %d)", self.name, self.homing.method)
            return Drive.VELOCITY, velocity, 0.0
        if state in (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE):
            return Drive.BRAKE, 0.0, 0.0
        return Drive.OFF, 0.0, 0.0

    def _cycle(self, latched: dict | None) -> None:
        if latched is not None:                    # OPERATIONAL: RPDO values and controlword
            if latched:
                self._store(latched)
            self._apply_controlword(self.values[CW])
        if self._following_error_pending and self.state == OPERATION_ENABLED:
            self._following_error_pending = False
            self._fault(EMCY_FOLLOWING_ERROR)
        p = self.physics
        p.step(*self._command(), cycles=self.sync_cycles)
        if self.state == QUICK_STOP_ACTIVE and p.braking_done and self.values[(cia402.QUICK_STOP_OPTION, 0)] < 5:
            self.state = SWITCH_ON_DISABLED        # options 1-4: stop, then disable
        elif self.state == FAULT_REACTION_ACTIVE and p.braking_done:
            self.state = FAULT
        self._update_actuals()
        if self.state == OPERATION_ENABLED and p.mode == Drive.POSITION and self.values[MODE] == Mode.CSP:
            demand = p.demand * self.counts_per_unit + self._offset
            if abs(demand - self._position) > self.values[(cia402.FOLLOWING_ERROR_WINDOW, 0)]:
                self._fault(EMCY_FOLLOWING_ERROR)

    def _update_actuals(self) -> None:
        p, v, cpu = self.physics, self.values, self.counts_per_unit
        if not self._frozen:
            self._position = _clamp(p.encoder_counts + self._offset, 32)
        v[(cia402.POSITION_ACTUAL, 0)] = self._position
        velocity = v[(cia402.VELOCITY_ACTUAL, 0)] = 0 if self._frozen else _clamp(p.velocity * cpu, 32)
        v[(cia402.TORQUE_ACTUAL, 0)] = _clamp(p.effort * self.per_mille, 16)
        mode = v[(cia402.MODES_DISPLAY, 0)] = v[MODE]
        v[(cia402.ERROR_CODE, 0)], v[(cia402.ERROR_REGISTER, 0)] = self.error_code, self.error_register
        extra = cia402.SW_REMOTE
        if self.state == OPERATION_ENABLED:
            if mode == Mode.HOMING:
                extra |= self.homing.status_bits(p.stopped)
            else:
                extra |= cia402.SW_MODE_12         # the drive follows the cyclic target
                if mode == Mode.CSP and abs(v[TARGET_POS] - self._position) <= TARGET_POSITION_WINDOW:
                    extra |= cia402.SW_TARGET_REACHED
                elif mode == Mode.CSV and abs(v[TARGET_VEL] - velocity) <= TARGET_VELOCITY_WINDOW:
                    extra |= cia402.SW_TARGET_REACHED
        elif self.state == QUICK_STOP_ACTIVE and p.braking_done:
            extra |= cia402.SW_TARGET_REACHED
        if self._following_error and mode == Mode.CSP:
            extra |= cia402.SW_MODE_13
        v[(cia402.STATUSWORD, 0)] = cia402.statusword_for(self.state, extra)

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

    def bus_off(self, fault: bool = True) -> None:
        """Silent until `recover()`. With `fault` the drive reacts as to a lost bus: fault
        0x8140, whose EMCY goes out on recovery."""
        with self._lock:
            super().bus_off()
            if fault:
                self._fault(EMCY_BUS_OFF_RECOVERED)

    # ------------------------------------------------------------ for tests and the sim API
    @property
    def statusword(self) -> int:
        return self.values[(cia402.STATUSWORD, 0)]

    @property
    def position_actual(self) -> int:
        return self.values[(cia402.POSITION_ACTUAL, 0)]
