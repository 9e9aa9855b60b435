"""Pure helpers of `armctl can`: parsing the command line's node ids, object addresses and
values, and decoding what CANopen frames carry (NMT states, EMCY codes, device type, units).

No I/O. Every parse error is a UsageError naming the argument, so the CLI exits 2 in one line.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from common.errors import ArmError


class UsageError(ArmError):
    """Bad command-line input; the message starts with the argument's name."""

    def __init__(self, argument: str, problem: str):
        super().__init__(f"{argument}: {problem}")
        self.argument = argument


# ------------------------------------------------------------------ arguments
def parse_node(text: str, argument: str = "NODE") -> int:
    """A node id 1..127, decimal or 0x-hex."""
    try:
        value = int(text, 0)
    except (TypeError, ValueError):
        raise UsageError(argument, f"expected a node id 1..127, got {text!r}") from None
    if not 1 <= value <= 127:
        raise UsageError(argument, f"expected a node id 1..127, got {value}")
    return value


def parse_nodes(text: str, argument: str = "--nodes") -> list[int]:
    """`1-127`, `3`, `1,2,5-6`: node ids, in order, each once."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        first = parse_node(lo, argument)
        last = parse_node(hi, argument) if sep else first
        if last < first:
            raise UsageError(argument, f"range {part.strip()!r} runs backwards")
        out += [n for n in range(first, last + 1) if n not in out]
    return out


_HEX = re.compile(r"^(0x)?[0-9a-f]+$", re.IGNORECASE)


def _hex_field(text: str, argument: str, what: str, limit: int) -> int:
    if not _HEX.match(text):
        raise UsageError(
            argument, f"{what} must be hexadecimal (e.g. 6041 or 0x6041), got {text!r}"
        )
    value = int(text, 16)
    if value > limit:
        raise UsageError(argument, f"{what} 0x{value:X} is out of range 0..0x{limit:X}")
    return value


def parse_address(text: str, argument: str = "INDEX[:SUB]") -> tuple[int, int]:
    """`6041`, `0x1018:1`, `1a00:0x02`: index and subindex, both hexadecimal (as in EDS
    files and drive manuals); the subindex defaults to 0."""
    index, _, sub = text.strip().partition(":")
    return (
        _hex_field(index, argument, "index", 0xFFFF),
        _hex_field(sub, argument, "subindex", 0xFF) if sub else 0,
    )


@dataclass(frozen=True)
class SdoType:
    name: str
    fmt: str | None  # struct format, None for str / hex (any length)

    @property
    def bounds(self) -> tuple[int, int]:
        bits = struct.calcsize(self.fmt) * 8
        signed = self.fmt.islower()
        return (-(1 << bits - 1), (1 << bits - 1) - 1) if signed else (0, (1 << bits) - 1)


TYPES = {
    t.name: t
    for t in (
        SdoType("u8", "<B"),
        SdoType("u16", "<H"),
        SdoType("u32", "<I"),
        SdoType("i8", "<b"),
        SdoType("i16", "<h"),
        SdoType("i32", "<i"),
        SdoType("str", None),
        SdoType("hex", None),
    )
}


def encode_value(text: str, type_name: str, argument: str = "VALUE") -> bytes:
    """The bytes of an SDO download: integers decimal or 0x-hex, range-checked for the type;
    str as UTF-8; hex as bytes (`01 02 ff` or `0102ff`)."""
    if type_name == "str":
        return text.encode()
    if type_name == "hex":
        digits = text.replace(" ", "").replace(":", "")
        digits = digits[2:] if digits.lower().startswith("0x") else digits
        if not digits or len(digits) % 2 or not _HEX.match(digits):
            raise UsageError(
                argument, f"expected bytes in hex (e.g. 01ff or '01 ff'), got {text!r}"
            )
        return bytes.fromhex(digits)
    kind = TYPES[type_name]
    try:
        value = int(text, 0)
    except ValueError:
        raise UsageError(argument, f"expected an integer for {type_name}, got {text!r}") from None
    lo, hi = kind.bounds
    if not lo <= value <= hi:
        raise UsageError(argument, f"{value} does not fit {type_name} ({lo}..{hi})")
    return struct.pack(kind.fmt, value)


def decode_value(data: bytes, type_name: str | None) -> int | str:
    """An uploaded value as the type says; without a type, an unsigned integer when it has 1,
    2 or 4 bytes, else the bytes in hex."""
    if type_name == "str":
        return data.rstrip(b"\0").decode("utf-8", errors="replace")
    if type_name == "hex" or (type_name is None and len(data) not in (1, 2, 4)):
        text = data.rstrip(b"\0")
        printable = type_name is None and text and all(32 <= b < 127 for b in text)
        return data.hex(" ") + (f" ({text.decode()!r})" if printable else "")
    fmt = TYPES[type_name].fmt if type_name else {1: "<B", 2: "<H", 4: "<I"}[len(data)]
    if len(data) != struct.calcsize(fmt):
        raise ValueError(
            f"the drive sent {len(data)} bytes ({data.hex(' ')}), {type_name} has "
            f"{struct.calcsize(fmt)}; read it with --type hex"
        )
    return struct.unpack(fmt, data)[0]


def show_value(value: int | str, data: bytes) -> str:
    """One line for people: integers in decimal and hex, the raw bytes in hex."""
    if isinstance(value, int):
        width = 2 * len(data)
        return f"{value} (0x{value & ((1 << 8 * len(data)) - 1):0{width}X})"
    return value


# ------------------------------------------------------------------ CANopen decoding
NMT_STATES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}
NMT_COMMANDS = {
    0x01: "start",
    0x02: "stop",
    0x80: "enter pre-operational",
    0x81: "reset node",
    0x82: "reset communication",
}


def nmt_state_name(byte: int) -> str:
    state = byte & 0x7F  # bit 7 is the node-guarding toggle
    return NMT_STATES.get(state, f"unknown 0x{state:02X}")


# CiA 301 emergency error codes, with the CiA 402 codes drives send most; the longest known
# prefix wins (0x8611 -> "following error", 0x86xx -> "positioning controller").
EMCY_CODES = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current, device input side",
    0x2200: "current inside the device",
    0x2300: "current, device output side",
    0x2310: "continuous over-current",
    0x2320: "short circuit / earth leakage",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4310: "drive temperature",
    0x5000: "device hardware",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x7000: "additional modules",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8230: "DAM MPDO not processed",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8300: "torque control",
    0x8400: "velocity speed controller",
    0x8500: "position controller",
    0x8600: "positioning controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
    0x8800: "winding controller",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}
ERROR_REGISTER_BITS = (
    "generic",
    "current",
    "voltage",
    "temperature",
    "communication",
    "device profile",
    "reserved",
    "manufacturer",
)


def emcy_text(code: int) -> str:
    for mask in (0xFFFF, 0xFF00, 0xF000):
        if code & mask in EMCY_CODES:
            return EMCY_CODES[code & mask]
    return "unknown"


def error_register_text(register: int) -> list[str]:
    return [name for bit, name in enumerate(ERROR_REGISTER_BITS) if register >> bit & 1]


def decode_emcy(node_id: int, data: bytes) -> dict:
    """An EMCY frame: error code, error register, the 5 manufacturer-specific bytes."""
    padded = bytes(data) + bytes(max(0, 8 - len(data)))
    code, register = struct.unpack_from("<HB", padded)
    return {
        "node": node_id,
        "code": code,
        "text": emcy_text(code),
        "error_register": register,
        "register_bits": error_register_text(register),
        "manufacturer": padded[3:8].hex(" "),
        "short": len(data) < 8,
    }


DEVICE_KINDS_402 = {0x01: "frequency converter", 0x02: "servo drive", 0x03: "stepper motor"}
CIA402_PROFILE = 402


def device_type_text(value: int) -> str:
    profile, extra = value & 0xFFFF, value >> 16
    if profile == CIA402_PROFILE:
        return f"CiA 402 {DEVICE_KINDS_402.get(extra & 0xFF, f'type 0x{extra & 0xFF:02X}')}"
    return f"profile {profile}" if profile else "no standard profile"


# SI units of 0x60A8/0x60A9 (CiA 402 after CiA 303-2): prefix byte, numerator, denominator.
UNIT_NAMES = {
    0x00: "",
    0x01: "m",
    0x03: "s",
    0x10: "rad",
    0x41: "deg",
    0x47: "min",
    0xB4: "rev",
    0xB5: "inc",
}
PREFIXES = {0: "", -1: "d", -2: "c", -3: "m", -6: "u", 3: "k"}
UNIT_INCREMENTS = 0x00B5_0000
UNIT_INCREMENTS_PER_S = 0x00B5_0300


def si_unit_text(value: int) -> str:
    exponent = struct.unpack("b", bytes([value >> 24 & 0xFF]))[0]
    num, den = value >> 16 & 0xFF, value >> 8 & 0xFF
    name = lambda code: UNIT_NAMES.get(code, f"unit 0x{code:02X}")  # noqa: E731
    prefix = PREFIXES.get(exponent, f"1e{exponent} ")
    text = prefix + name(num) + (f"/{name(den)}" if den else "")
    return f"{text} (0x{value:08X})"


def supported_modes_text(bits: int) -> list[str]:
    """0x6502: bit (mode - 1) per standard mode."""
    names = {1: "pp", 2: "vl", 3: "pv", 4: "tq", 6: "hm", 7: "ip", 8: "csp", 9: "csv", 10: "cst"}
    return [names[m] for m in sorted(names) if bits >> (m - 1) & 1]
