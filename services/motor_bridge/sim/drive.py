"""One emulated CiA 402 servo drive: CSP/CSV/homing, monitoring, the actual values.

The CANopen side (NMT, SDO, PDOs as the master mapped them, EMCY, the drive's own clock) is
`CanopenSlave`; the state machine, quick stop, faults and fault injection are
`DriveStateMachine` (drive_states.py); this class is what happens at every step: latch the RPDO
values, run the controlword through the state machine, drive an `AxisPhysics` for the step, and
refresh the actual values the TPDOs carry, in user units.
"""

from __future__ import annotations

import logging
import time

from canopen.sdo import SdoAbortedError

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.cia402 import (
    FAULT,
    FAULT_REACTION_ACTIVE,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    SWITCH_ON_DISABLED,
    Mode,
)
from services.motor_bridge.sim import units
from services.motor_bridge.sim.comm_objects import ERROR_HISTORY, REBOOT_REQUEST, REBOOT_SIGNATURE
from services.motor_bridge.sim.dictionary import (
    ABORT_CONNECTION,
    PROFILE_DECELERATION,
    QUICK_STOP_DECELERATION,
    drive_object_dictionary,
)
from services.motor_bridge.sim.drive_states import (
    ABORT_OPTIONS,
    CW,
    DISPLAY,
    EMCY_FOLLOWING_ERROR,
    MODE,
    POWERED,
    QS_OPTION,
    QUICK_STOP_OPTIONS,
    STAY_IN_QUICK_STOP,
    TARGET_POS,
    TARGET_VEL,
    VEL_OFFSET,
    DriveStateMachine,
)
from services.motor_bridge.sim.homing import Homing
from services.motor_bridge.sim.pdo import ABORT_VALUE_RANGE
from services.motor_bridge.sim.physics import AxisPhysics, Drive
from services.motor_bridge.sim.variant import STANDARD, DriveVariant, factor_group

log = logging.getLogger("motor_bridge.sim.drive")


def _clamp(value: float, bits: int) -> int:
    limit = 1 << (bits - 1)
    return max(-limit, min(limit - 1, round(value)))


class SimDrive(DriveStateMachine):
    """A simulated servo drive. `attach(network)`, then `start()` sends the boot-up message."""

    def __init__(
        self,
        node_id: int,
        physics: AxisPhysics,
        *,
        cycle_s: float,
        rated_effort: float,
        name: str = "",
        variant: DriveVariant = STANDARD,
    ):
        self.variant = variant
        self.counts_per_unit = physics.params.counts_per_unit  # increments per m or rad
        factors = factor_group(variant, name, self.counts_per_unit)
        od = drive_object_dictionary(node_id, variant, factors=factors, cycle_s=cycle_s)
        allowed = {
            MODE: frozenset(int(m) for m in Mode),
            (cia402.HOMING_METHOD, 0): frozenset(variant.homing_methods),
            QS_OPTION: QUICK_STOP_OPTIONS,
            (ABORT_CONNECTION, 0): ABORT_OPTIONS,
        }
        super().__init__(node_id, od, allowed, name, cycle_s)
        self.physics = physics
        self.per_mille = 1000.0 / rated_effort  # effort (N or N m) -> 0x6077
        self.dc_link = True  # main power present (statusword bit 4)
        self.error_code = 0
        self._following_error = self._following_error_pending = self._frozen = False
        self._reboot_due: float | None = None
        self._reset_application()

    def _reset_application(self) -> None:
        self.state, self._cw_prev, self._offset = SWITCH_ON_DISABLED, 0, 0
        self.homing = Homing(self.cycle_s)
        self.error_code = self.error_register = 0
        self._following_error = self._following_error_pending = False
        self._mode_due: float | None = None
        self.user_per_unit = units.user_per_unit(self.values, self.counts_per_unit)
        self._set_decelerations()
        self._position = 0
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
            del decoded[MODE]  # an unsupported mode from a PDO is ignored
        changed = mode is not None and mode != self.values[MODE]
        self.values.update(decoded)
        if changed:
            self._mode_written()

    def _check_object(self, index: int, subindex: int, value: int) -> None:
        if index == ERROR_HISTORY and subindex == 0 and value != 0:
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # only 0 (clear the history) may be written
        if index in units.FACTOR_OBJECTS and value == 0:
            raise SdoAbortedError(units.ABORT_VALUE_TOO_LOW)
        if index == REBOOT_REQUEST and value != REBOOT_SIGNATURE:
            raise SdoAbortedError(ABORT_VALUE_RANGE)

    def _object_written(self, index: int, subindex: int, value: int) -> None:
        if (index, subindex) == CW:
            self._apply_controlword(value)
        elif (index, subindex) == MODE:
            self._mode_written()
        elif index in (QUICK_STOP_DECELERATION, PROFILE_DECELERATION):
            self._set_decelerations()
        elif index in units.FACTOR_OBJECTS:
            self._factors_written()
        elif index == ERROR_HISTORY:
            units.clear_history(self.values)
        elif index == REBOOT_REQUEST:
            self._reboot_due = time.monotonic()  # after the SDO answer, from the drive's clock
            self.clock.poke()
        self._update_actuals()

    def _factors_written(self) -> None:
        old, self.user_per_unit = (
            self.user_per_unit,
            units.user_per_unit(self.values, self.counts_per_unit),
        )
        self._offset = round(self._offset * self.user_per_unit / old)
        self.values[(units.SI_UNIT_POSITION, 0)], self.values[(units.SI_UNIT_VELOCITY, 0)] = (
            units.si_codes(self.values, self.objects.defaults)
        )
        self._set_decelerations()

    def _set_decelerations(self) -> None:
        """Quick stop (0x6085) and slow-down (0x6084) ramps in m/s^2 or rad/s^2; 0 is the
        drive's own."""
        own = self.physics.params.quick_stop_decel
        quick, slow = (
            self.values[(QUICK_STOP_DECELERATION, 0)],
            self.values[(PROFILE_DECELERATION, 0)],
        )
        self._quick_decel = quick / self.user_per_unit if quick else own
        self._slow_decel = slow / self.user_per_unit if slow else own / 2
        self._limit_decel = self.physics.params.max_force / self.physics.params.inertia

    def _mode_written(self) -> None:
        lag = self.variant.mode_switch_lag_s
        if lag:
            self._mode_due = time.monotonic() + lag  # 0x6061 follows when the drive is done
            self.clock.poke()
        else:
            self._switch_mode()

    def _switch_mode(self) -> None:
        self._mode_due = None
        if self.values[MODE] != Mode.HOMING:
            self.homing.interrupt()
        self.values[DISPLAY] = self.values[MODE]

    def _device_timers(self, now: float) -> float | None:
        if self._reboot_due is not None and now >= self._reboot_due:
            self._reboot_due = None
            self.power_cycle()
        if self._mode_due is not None and now >= self._mode_due:
            self._switch_mode()
            self._update_actuals()
        return self._mode_due

    @property
    def _moving(self) -> bool:
        return self.state in POWERED or not self.physics.idle

    # ------------------------------------------------------------ one step
    def _command(self) -> tuple[Drive, float, float]:
        state, v, upu = self.state, self.values, self.user_per_unit
        if state == OPERATION_ENABLED:
            mode = v[DISPLAY]  # the mode the drive is in, not the one asked for
            if mode == Mode.CSP:
                return Drive.POSITION, (v[TARGET_POS] - self._offset) / upu, v[VEL_OFFSET] / upu
            if mode == Mode.CSV:
                return Drive.VELOCITY, (v[TARGET_VEL] + v[VEL_OFFSET]) / upu, 0.0
            velocity, home_now = self.homing.step(
                self.physics.home_switch_active, self.physics.stopped
            )
            if home_now:
                self._offset = v[(cia402.HOME_OFFSET, 0)] - round(
                    self.physics.encoder_counts * upu / self.counts_per_unit
                )
                log.info("%s: homed (method %d)", self.name, self.homing.method)
            return Drive.VELOCITY, velocity, 0.0
        if state in (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE):
            return Drive.BRAKE, 0.0, 0.0
        return Drive.OFF, 0.0, 0.0

    def _cycle(self, latched: dict | None) -> None:
        if latched is not None:  # OPERATIONAL at a SYNC: RPDO values and controlword
            if latched:
                self._store(latched)
            self._apply_controlword(self.values[CW])
        if self._mode_due is not None and time.monotonic() >= self._mode_due:
            self._switch_mode()
        if self._following_error_pending and self.state == OPERATION_ENABLED:
            self._following_error_pending = False
            self._fault(EMCY_FOLLOWING_ERROR)
        p = self.physics
        if not p.idle or self.state in POWERED:  # at rest and unpowered: nothing to integrate
            p.step(*self._command(), cycles=self.sync_cycles)
        if (
            p.braking_done
            and self.state == QUICK_STOP_ACTIVE
            and self.values[QS_OPTION] not in STAY_IN_QUICK_STOP
        ):
            self.state = SWITCH_ON_DISABLED  # options 1-4: stop, then disable
        elif self.state == FAULT_REACTION_ACTIVE and p.braking_done:
            self.state = FAULT
        self._update_actuals()
        if (
            self.state == OPERATION_ENABLED
            and p.mode == Drive.POSITION
            and self.values[DISPLAY] == Mode.CSP
        ):
            demand = p.demand * self.user_per_unit + self._offset
            if abs(demand - self._position) > self.values[(cia402.FOLLOWING_ERROR_WINDOW, 0)]:
                self._fault(EMCY_FOLLOWING_ERROR)

    def _update_actuals(self) -> None:
        p, v, upu = self.physics, self.values, self.user_per_unit
        if not self._frozen:
            self._position = _clamp(
                p.encoder_counts * upu / self.counts_per_unit + self._offset, 32
            )
        v[(cia402.POSITION_ACTUAL, 0)] = self._position
        v[(cia402.VELOCITY_ACTUAL, 0)] = 0 if self._frozen else _clamp(p.velocity * upu, 32)
        v[(cia402.TORQUE_ACTUAL, 0)] = _clamp(p.effort * self.per_mille, 16)
        v[(cia402.ERROR_CODE, 0)], v[(cia402.ERROR_REGISTER, 0)] = (
            self.error_code,
            self.error_register,
        )
        v[(cia402.STATUSWORD, 0)] = self._statusword()

    def _statusword(self) -> int:
        state, mode, p = self.state, self.values[DISPLAY], self.physics
        extra = cia402.SW_REMOTE
        if self.state == OPERATION_ENABLED:
            if mode == Mode.HOMING:
                extra |= self.homing.status_bits(p.stopped)
            else:
                extra |= cia402.SW_MODE_12  # CSP/CSV: the drive follows the target; bit 10 reserved
        elif state == QUICK_STOP_ACTIVE and p.braking_done:
            extra |= cia402.SW_TARGET_REACHED
        if self._following_error and mode == Mode.CSP:
            extra |= cia402.SW_MODE_13
        word = cia402.statusword_for(state, extra) & ~cia402.SW_VOLTAGE_ENABLED
        return word | (cia402.SW_VOLTAGE_ENABLED if self.dc_link else 0)

    # ------------------------------------------------------------ for tests and the sim API
    @property
    def statusword(self) -> int:
        return self.values[(cia402.STATUSWORD, 0)]

    @property
    def position_actual(self) -> int:
        return self.values[(cia402.POSITION_ACTUAL, 0)]
