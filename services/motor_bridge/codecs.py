"""CANopen frame codecs and unit scaling for the bridge and the emulator. Pure, no I/O.

Every encoder returns a `Frame` (11-bit id + data); decoders take the data bytes of a frame
the caller has already dispatched by id (`split_cob_id`). Multi-byte fields are little-endian,
as CANopen sends them. Values that do not fit their field raise ValueError naming the field.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from services.motor_bridge import cia402

# ---------------------------------------------------------------- COB-IDs (predefined set)
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
HEARTBEAT_BASE = 0x700

_RPDO1 = struct.Struct("<Hi")      # controlword, target position (CSP) or target velocity (CSV)
_TPDO1 = struct.Struct("<Hih")     # statusword, position actual, torque actual (per mille)
_TPDO2 = struct.Struct("<i")       # velocity actual
_NMT = struct.Struct("<BB")        # command specifier, node id (0 = all)
_HEARTBEAT = struct.Struct("<B")
_EMCY = struct.Struct("<HB5s")     # error code, error register, manufacturer bytes

I16 = (-(1 << 15), (1 << 15) - 1)
I32 = (-(1 << 31), (1 << 31) - 1)


@dataclass(frozen=True)
class Frame:
    can_id: int          # 11-bit COB-ID
    data: bytes


def split_cob_id(can_id: int) -> tuple[int, int]:
    """(function base, node id): 0x183 -> (0x180, 3); SYNC is (0x080, 0), EMCY (0x080, node)."""
    return can_id & 0x780, can_id & 0x07F


def _node(node_id: int) -> int:
    if not 1 <= node_id <= 127:
        raise ValueError(f"node_id: expected 1..127, got {node_id}")
    return node_id


def _pack(s: struct.Struct, fields: str, *values) -> bytes:
    try:
        return s.pack(*values)
    except struct.error as exc:      # name the fields: struct's message does not
        raise ValueError(f"{fields}: {values} do not fit ({exc})") from None


def _unpack(s: struct.Struct, what: str, data: bytes) -> tuple:
    if len(data) != s.size:
        raise ValueError(f"{what}: expected {s.size} bytes, got {len(data)}")
    return s.unpack(data)


# ---------------------------------------------------------------- PDOs
@dataclass(frozen=True)
class Rpdo1:
    controlword: int
    target: int          # counts (CSP) or counts/s (CSV): the axis' mode says which


@dataclass(frozen=True)
class Tpdo1:
    statusword: int
    position_actual: int     # counts
    torque_actual: int       # per mille of rated torque


def encode_rpdo1(node_id: int, controlword: int, target: int) -> Frame:
    return Frame(RPDO1_BASE + _node(node_id), _pack(_RPDO1, "controlword, target", controlword, target))


def decode_rpdo1(data: bytes) -> Rpdo1:
    return Rpdo1(*_unpack(_RPDO1, "RPDO1", data))


def encode_tpdo1(node_id: int, statusword: int, position_actual: int, torque_actual: int) -> Frame:
    return Frame(TPDO1_BASE + _node(node_id), _pack(_TPDO1, "statusword, position_actual, torque_actual",
                                                    statusword, position_actual, torque_actual))


def decode_tpdo1(data: bytes) -> Tpdo1:
    return Tpdo1(*_unpack(_TPDO1, "TPDO1", data))


def encode_tpdo2(node_id: int, velocity_actual: int) -> Frame:
    return Frame(TPDO2_BASE + _node(node_id), _pack(_TPDO2, "velocity_actual", velocity_actual))


def decode_tpdo2(data: bytes) -> int:
    return _unpack(_TPDO2, "TPDO2", data)[0]


# The mappings the bridge writes (0x1600/0x1A00...): (index, subindex, bits).
RPDO1_MAP_CSP = ((cia402.CONTROLWORD, 0, 16), (cia402.TARGET_POSITION, 0, 32))
RPDO1_MAP_CSV = ((cia402.CONTROLWORD, 0, 16), (cia402.TARGET_VELOCITY, 0, 32))
TPDO1_MAP = ((cia402.STATUSWORD, 0, 16), (cia402.POSITION_ACTUAL, 0, 32), (cia402.TORQUE_ACTUAL, 0, 16))
TPDO2_MAP = ((cia402.VELOCITY_ACTUAL, 0, 32),)


def encode_mapping(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry: U32 `index << 16 | subindex << 8 | bits`."""
    if not (0 <= index <= 0xFFFF and 0 <= subindex <= 0xFF and 1 <= bits <= 64):
        raise ValueError(f"mapping entry: index 0..0xFFFF, subindex 0..0xFF, bits 1..64; got "
                         f"({index:#x}, {subindex}, {bits})")
    return index << 16 | subindex << 8 | bits


def decode_mapping(value: int) -> tuple[int, int, int]:
    if not 0 <= value <= 0xFFFFFFFF:
        raise ValueError(f"mapping entry: expected a U32, got {value}")
    return value >> 16, value >> 8 & 0xFF, value & 0xFF


# ---------------------------------------------------------------- NMT, SYNC, heartbeat
class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


def encode_nmt(command: NmtCommand, node_id: int = 0) -> Frame:
    """node_id 0 addresses every node."""
    if not 0 <= node_id <= 127:
        raise ValueError(f"node_id: expected 0..127, got {node_id}")
    return Frame(NMT_ID, _NMT.pack(NmtCommand(command), node_id))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    cs, node = _unpack(_NMT, "NMT", data)
    return NmtCommand(cs), node


def encode_sync() -> Frame:
    return Frame(SYNC_ID, b"")


def encode_heartbeat(node_id: int, state: NmtState) -> Frame:
    return Frame(HEARTBEAT_BASE + _node(node_id), _HEARTBEAT.pack(NmtState(state)))


def decode_heartbeat(data: bytes) -> NmtState:
    (byte,) = _unpack(_HEARTBEAT, "heartbeat", data)
    try:
        return NmtState(byte & 0x7F)       # bit 7 is node guarding's toggle bit
    except ValueError:
        raise ValueError(f"heartbeat: unknown NMT state {byte & 0x7F}") from None


# ---------------------------------------------------------------- EMCY
EMCY_DESCRIPTIONS = {
    0x0000: "error reset or no error", 0x1000: "generic error", 0x2310: "continuous over-current",
    0x3210: "DC link over-voltage", 0x3220: "DC link under-voltage", 0x4310: "drive temperature too high",
    0x5530: "EEPROM / data storage error", 0x7300: "sensor (encoder) error",
    0x8110: "CAN overrun (objects lost)", 0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error", 0x8140: "recovered from bus-off",
    0x8611: "following error", 0x8612: "reference limit",
}
# Fallbacks by error class (CiA 301 table 21), most specific prefix first.
_EMCY_CLASSES = ((0xFF00, 0xFF00, "manufacturer specific"), (0xF000, 0xF000, "additional functions"),
                 (0xF000, 0x1000, "generic error"), (0xF000, 0x2000, "current"), (0xF000, 0x3000, "voltage"),
                 (0xF000, 0x4000, "temperature"), (0xF000, 0x5000, "device hardware"),
                 (0xF000, 0x6000, "device software"), (0xF000, 0x7000, "additional modules"),
                 (0xFF00, 0x8600, "positioning controller"), (0xF000, 0x8000, "monitoring / communication"),
                 (0xF000, 0x9000, "external error"))


@dataclass(frozen=True)
class Emcy:
    error_code: int
    error_register: int
    manufacturer: bytes
    description: str


def describe_emcy(error_code: int) -> str:
    if error_code in EMCY_DESCRIPTIONS:
        return EMCY_DESCRIPTIONS[error_code]
    for mask, value, text in _EMCY_CLASSES:
        if error_code & mask == value:
            return f"{text} ({error_code:#06x})"
    return f"unknown error ({error_code:#06x})"


def encode_emcy(node_id: int, error_code: int, error_register: int, manufacturer: bytes = b"") -> Frame:
    if len(manufacturer) > 5:
        raise ValueError(f"manufacturer: at most 5 bytes, got {len(manufacturer)}")
    return Frame(EMCY_BASE + _node(node_id), _pack(_EMCY, "error_code, error_register",
                                                   error_code, error_register, manufacturer))


def decode_emcy(data: bytes) -> Emcy:
    code, register, manufacturer = _unpack(_EMCY, "EMCY", data)
    return Emcy(code, register, manufacturer, describe_emcy(code))


# ---------------------------------------------------------------- unit scaling
def _to_int(value: float, name: str, what: str, bounds: tuple[int, int]) -> int:
    if not math.isfinite(value):
        raise ValueError(f"{name}: {what} {value!r} is not finite")
    n = round(value)
    if not bounds[0] <= n <= bounds[1]:
        raise ValueError(f"{name}: {what} {n} overflows its field [{bounds[0]}, {bounds[1]}]")
    return n


def _position_scale(axis) -> float:
    """Drive position units per m or rad: encoder counts unless the axis says the drive speaks
    another unit (its factor group)."""
    return getattr(axis, "position_per_unit", 0.0) or axis.counts_per_unit


def _velocity_scale(axis) -> float:
    return getattr(axis, "velocity_per_unit", 0.0) or axis.counts_per_unit


def position_to_counts(axis, position: float) -> int:
    """m or rad -> the drive's position units (encoder counts by default, I32), rounded."""
    return _to_int(position * _position_scale(axis), axis.name, "position counts", I32)


def counts_to_position(axis, counts: int) -> float:
    return counts / _position_scale(axis)


def velocity_to_counts(axis, velocity: float) -> int:
    """m/s or rad/s -> the drive's velocity units (counts/s by default, I32)."""
    return _to_int(velocity * _velocity_scale(axis), axis.name, "velocity counts/s", I32)


def counts_to_velocity(axis, counts_per_s: int) -> float:
    return counts_per_s / _velocity_scale(axis)


def per_mille_to_torque(axis, per_mille: int, factor: float = 1.0) -> float:
    """Torque actual (per mille of rated) -> N m at the motor, times `factor` (e.g. N at the belt)."""
    return per_mille * axis.rated_torque_nm / 1000.0 * factor


def torque_to_per_mille(axis, torque: float, factor: float = 1.0) -> int:
    """The inverse of per_mille_to_torque (I16)."""
    return _to_int(torque / factor / axis.rated_torque_nm * 1000.0, axis.name, "torque per mille", I16)
