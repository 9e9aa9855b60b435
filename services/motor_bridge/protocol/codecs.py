"""CANopen frames the bridge sends and receives, and unit scaling. Pure, no I/O.

Only what production uses: RPDO1/RPDO2, SYNC, NMT and the master's heartbeat out; TPDO1,
TPDO2 and EMCY in. COB-IDs and sizes come from protocol/pdo_layout.py. Multi-byte fields are
little-endian, as CANopen sends them. Values that do not fit their field raise ValueError
naming the field.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from services.motor_bridge.protocol import pdo_layout as pdo
from services.motor_bridge.protocol.pdo_layout import NmtCommand, NmtState  # noqa: F401 (re-exported)

_RPDO1 = struct.Struct("<Hi")  # controlword, target position (CSP) or target velocity (CSV)
_RPDO2 = struct.Struct("<i")  # velocity offset
_TPDO1 = struct.Struct("<Hih")  # statusword, position actual, torque actual (per mille)
_TPDO2 = struct.Struct("<i")  # velocity actual
_NMT = struct.Struct("<BB")  # command specifier, node id (0 = all)
_HEARTBEAT = struct.Struct("<B")
_EMCY = struct.Struct("<HB5s")  # error code, error register, manufacturer bytes
assert (_RPDO1.size, _RPDO2.size, _TPDO1.size, _TPDO2.size) == (
    pdo.RPDO1_BYTES,
    pdo.RPDO2_BYTES,
    pdo.TPDO1_BYTES,
    pdo.TPDO2_BYTES,
), "codecs follow pdo_layout"

I16 = (-(1 << 15), (1 << 15) - 1)
I32 = (-(1 << 31), (1 << 31) - 1)


@dataclass(frozen=True)
class Frame:
    can_id: int  # 11-bit COB-ID
    data: bytes


def _node(node_id: int) -> int:
    if not 1 <= node_id <= 127:
        raise ValueError(f"node_id: expected 1..127, got {node_id}")
    return node_id


def _pack(s: struct.Struct, fields: str, *values) -> bytes:
    try:
        return s.pack(*values)
    except struct.error as exc:  # name the fields: struct's message does not
        raise ValueError(f"{fields}: {values} do not fit ({exc})") from None


def _unpack(s: struct.Struct, what: str, data: bytes) -> tuple:
    if len(data) != s.size:
        raise ValueError(f"{what}: expected {s.size} bytes, got {len(data)}")
    return s.unpack(data)


# ---------------------------------------------------------------- PDOs
@dataclass(frozen=True)
class Tpdo1:
    statusword: int
    position_actual: int  # counts
    torque_actual: int  # per mille of rated torque


def encode_rpdo1(node_id: int, controlword: int, target: int) -> Frame:
    return Frame(
        pdo.RPDO1_BASE + _node(node_id), _pack(_RPDO1, "controlword, target", controlword, target)
    )


def encode_rpdo2(node_id: int, velocity_offset: int) -> Frame:
    return Frame(pdo.RPDO2_BASE + _node(node_id), _pack(_RPDO2, "velocity_offset", velocity_offset))


def decode_tpdo1(data: bytes) -> Tpdo1:
    return Tpdo1(*_unpack(_TPDO1, "TPDO1", data))


def decode_tpdo2(data: bytes) -> int:
    return _unpack(_TPDO2, "TPDO2", data)[0]


# ---------------------------------------------------------------- NMT, SYNC, heartbeat
def encode_nmt(command: NmtCommand, node_id: int = 0) -> Frame:
    """node_id 0 addresses every node."""
    if not 0 <= node_id <= 127:
        raise ValueError(f"node_id: expected 0..127, got {node_id}")
    return Frame(pdo.NMT_ID, _NMT.pack(NmtCommand(command), node_id))


def encode_sync() -> Frame:
    return Frame(pdo.SYNC_ID, b"")


def encode_heartbeat(node_id: int, state: NmtState) -> Frame:
    return Frame(pdo.HEARTBEAT_BASE + _node(node_id), _HEARTBEAT.pack(NmtState(state)))


def is_boot_up(data: bytes) -> bool:
    """A heartbeat frame saying the node just booted (bit 7 is node guarding's toggle bit)."""
    return len(data) >= 1 and data[0] & 0x7F == NmtState.BOOT_UP


# ---------------------------------------------------------------- EMCY
EMCY_DESCRIPTIONS = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4310: "drive temperature too high",
    0x5530: "EEPROM / data storage error",
    0x7300: "sensor (encoder) error",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus-off",
    0x8611: "following error",
    0x8612: "reference limit",
}
# Fallbacks by error class (CiA 301 table 21), most specific prefix first.
_EMCY_CLASSES = (
    (0xFF00, 0xFF00, "manufacturer specific"),
    (0xF000, 0xF000, "additional functions"),
    (0xF000, 0x1000, "generic error"),
    (0xF000, 0x2000, "current"),
    (0xF000, 0x3000, "voltage"),
    (0xF000, 0x4000, "temperature"),
    (0xF000, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xF000, 0x7000, "additional modules"),
    (0xFF00, 0x8600, "positioning controller"),
    (0xF000, 0x8000, "monitoring / communication"),
    (0xF000, 0x9000, "external error"),
)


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
    """Torque actual (per mille of rated) -> N m at the motor, times `factor` (e.g. N at the
    belt)."""
    return per_mille * axis.rated_torque_nm / 1000.0 * factor
