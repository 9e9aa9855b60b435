"""CiA 402 (drives and motion control) essentials shared by the master and the emulator.

Pure: object indices, statusword decoding, controlword commands and the drive-side state
machine's transition function. No I/O.
"""

from __future__ import annotations

from enum import IntEnum

from common import messages

# ---------------------------------------------------------------- object dictionary indices
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
DEVICE_NAME = 0x1008
CONSUMER_HEARTBEAT = 0x1016  # sub 1..n: master node id << 16 | time in ms
HEARTBEAT_TIME = 0x1017
ABORT_CONNECTION = 0x6007  # what a drive does when it loses the master (0x1016 timeout, bus-off)
INTERPOLATION_PERIOD = 0x60C2  # sub 1 value, sub 2 exponent (s = value * 10^exponent)
SI_UNIT_POSITION = 0x60A8
SI_UNIT_VELOCITY = 0x60A9
IDENTITY = 0x1018  # sub 1 vendor, 2 product, 3 revision, 4 serial
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
TORQUE_ACTUAL = 0x6077
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
HOMING_METHOD = 0x6098
HOMING_SPEEDS = 0x6099  # sub 1 switch search, 2 zero search (counts/s)
HOMING_ACCELERATION = 0x609A
VELOCITY_OFFSET = 0x60B1
QUICK_STOP_DECELERATION = 0x6085  # acceleration units (velocity units per second)
TARGET_VELOCITY = 0x60FF
ERROR_CODE = 0x603F

DEVICE_TYPE_SERVO = 0x00020192  # CiA 402, servo drive
PROFILE_402 = 0x0192  # the low 16 bits of 0x1000 of every CiA 402 device


class Mode(IntEnum):
    """Modes of operation (0x6060) this stack uses."""

    HOMING = 6
    CSP = 8  # cyclic synchronous position
    CSV = 9  # cyclic synchronous velocity


class Command(IntEnum):
    """Controlword values of the device control commands (bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


# Controlword bit 4 in homing mode: start homing.
CW_HOMING_START = 0x0010

# The contract's drive_state strings are the state names of CiA 402.
NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY_TO_SWITCH_ON = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = messages.OPERATION_ENABLED  # the contract's one spelling
QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
FAULT = "FAULT"
STATES = (
    NOT_READY,
    SWITCH_ON_DISABLED,
    READY_TO_SWITCH_ON,
    SWITCHED_ON,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    FAULT_REACTION_ACTIVE,
    FAULT,
)

# (mask, value) per state, in the order of the standard's table.
_STATUS_PATTERNS = (
    (0x4F, 0x00, NOT_READY),
    (0x4F, 0x40, SWITCH_ON_DISABLED),
    (0x6F, 0x21, READY_TO_SWITCH_ON),
    (0x6F, 0x23, SWITCHED_ON),
    (0x6F, 0x27, OPERATION_ENABLED),
    (0x6F, 0x07, QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, FAULT),
)
_STATUS_BITS = {
    NOT_READY: 0x0000,
    SWITCH_ON_DISABLED: 0x0040,
    READY_TO_SWITCH_ON: 0x0021,
    SWITCHED_ON: 0x0023,
    OPERATION_ENABLED: 0x0027,
    QUICK_STOP_ACTIVE: 0x0007,
    FAULT_REACTION_ACTIVE: 0x000F,
    FAULT: 0x0008,
}
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # 1 = NOT in quick stop
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_MODE_12 = 0x1000  # homing attained / CSP-CSV: drive follows the target
SW_MODE_13 = 0x2000  # homing error / CSP: following error


def state_from_statusword(statusword: int) -> str:
    for mask, value, name in _STATUS_PATTERNS:
        if statusword & mask == value:
            return name
    return NOT_READY


def statusword_for(state: str, extra: int = 0) -> int:
    """The statusword a drive in `state` reports; `extra` ORs in bits 4, 7, 9-13."""
    bits = _STATUS_BITS[state]
    if state not in (
        QUICK_STOP_ACTIVE,
        SWITCH_ON_DISABLED,
        NOT_READY,
        FAULT,
        FAULT_REACTION_ACTIVE,
    ):
        bits |= SW_QUICK_STOP
    if state in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
        bits |= SW_VOLTAGE_ENABLED
    return bits | extra


def command_of(controlword: int) -> Command | None:
    """Which device control command a controlword carries (bit 7 handled by the caller)."""
    cw = controlword & 0x0F
    if cw & 0x02 == 0:
        return Command.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return Command.QUICK_STOP
    if cw & 0x07 == 0x06:
        return Command.SHUTDOWN
    if cw == 0x07:
        return Command.SWITCH_ON
    if cw == 0x0F:
        return Command.ENABLE_OPERATION
    return None


def next_state(state: str, controlword: int, previous_controlword: int) -> str:
    """The drive's state after receiving `controlword` (CiA 402 transitions 2-12, 15-16).

    Fault reset acts on the rising edge of bit 7. Quick stop from OPERATION ENABLED goes to
    QUICK STOP ACTIVE; the emulator moves on to SWITCH ON DISABLED once stopped (option 2).
    """
    if state == FAULT:
        rising = controlword & 0x80 and not previous_controlword & 0x80
        return SWITCH_ON_DISABLED if rising else FAULT
    if state in (NOT_READY, FAULT_REACTION_ACTIVE):
        return state
    cmd = command_of(controlword)
    if cmd is Command.DISABLE_VOLTAGE:
        return SWITCH_ON_DISABLED
    if cmd is None:  # no command of the table: the state stays
        return state
    if state == SWITCH_ON_DISABLED:
        return READY_TO_SWITCH_ON if cmd is Command.SHUTDOWN else state
    if state == READY_TO_SWITCH_ON:
        if cmd is Command.QUICK_STOP:
            return SWITCH_ON_DISABLED
        if cmd is Command.SWITCH_ON:
            return SWITCHED_ON
        if cmd is Command.ENABLE_OPERATION:  # 3 then 4 in one step, as drives allow
            return OPERATION_ENABLED
        return state
    if state == SWITCHED_ON:
        return {
            Command.QUICK_STOP: SWITCH_ON_DISABLED,
            Command.SHUTDOWN: READY_TO_SWITCH_ON,
            Command.ENABLE_OPERATION: OPERATION_ENABLED,
        }.get(cmd, state)
    if state == OPERATION_ENABLED:
        return {
            Command.QUICK_STOP: QUICK_STOP_ACTIVE,
            Command.SHUTDOWN: READY_TO_SWITCH_ON,
            Command.DISABLE_OPERATION: SWITCHED_ON,
        }.get(cmd, state)
    if state == QUICK_STOP_ACTIVE:
        return state  # leaves only by disable voltage (above) or when the stop completes
    return state


def controlword_towards(state: str, target: str) -> int | None:
    """The next controlword the master sends to move a drive from `state` towards `target`
    (OPERATION ENABLED or SWITCH ON DISABLED); None once there or when it needs a fault reset."""
    if state == target:
        return None
    if target == SWITCH_ON_DISABLED:
        return None if state in (FAULT, FAULT_REACTION_ACTIVE) else int(Command.DISABLE_VOLTAGE)
    if state in (FAULT, FAULT_REACTION_ACTIVE, NOT_READY):
        return None
    return {
        SWITCH_ON_DISABLED: Command.SHUTDOWN,
        READY_TO_SWITCH_ON: Command.SWITCH_ON,
        SWITCHED_ON: Command.ENABLE_OPERATION,
        QUICK_STOP_ACTIVE: Command.DISABLE_VOLTAGE,
    }[state].value
