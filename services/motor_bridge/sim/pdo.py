"""PDO channels of the emulated drive, built from what the master wrote to 0x14xx-0x1Axx.

Each channel precomputes one `struct.Struct` for its mapping so the per-SYNC work is a single
pack or unpack. Mapping writes are checked the way CiA 301 asks (objects exist, are mappable,
lengths match, at most 64 bits, mapping only changed while the PDO is invalid).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen import ObjectDictionary
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from services.motor_bridge.protocol.pdo_layout import PDO_INVALID, split_mapping_entry

ABORT_NOT_IN_OD = 0x0602_0000
ABORT_NOT_MAPPABLE = 0x0604_0041
ABORT_PDO_TOO_LONG = 0x0604_0042
ABORT_INCOMPATIBLE = 0x0604_0043
ABORT_VALUE_RANGE = 0x0609_0030
ABORT_DEVICE_STATE = 0x0800_0022

_FORMATS = {
    (8, False): "B",
    (8, True): "b",
    (16, False): "H",
    (16, True): "h",
    (32, False): "I",
    (32, True): "i",
}
_SIGNED = {0x02, 0x03, 0x04}  # INTEGER8/16/32


@dataclass(frozen=True)
class PdoChannel:
    """One valid PDO: its COB-ID, transmission type and the (index, subindex) it carries."""

    cob_id: int
    transmission_type: int
    keys: tuple[tuple[int, int], ...]
    codec: struct.Struct
    inhibit_s: float = 0.0  # TPDO: no two frames closer than this (0x18xx:3, 100 us units)
    event_s: float = 0.0  # TPDO: a frame at least this often; RPDO: its deadline (xx:5, ms)

    @property
    def synchronous(self) -> bool:
        return self.transmission_type <= 240

    @property
    def event_driven(self) -> bool:
        """Sent on change (and by the event timer): 254 manufacturer-specific, 255
        profile-specific."""
        return self.transmission_type >= 254


def mapped_object(od: ObjectDictionary, index: int, subindex: int) -> ODVariable:
    if index not in od:
        raise SdoAbortedError(ABORT_NOT_IN_OD)
    obj = od[index]
    if not isinstance(obj, ODVariable):
        if subindex not in obj:
            raise SdoAbortedError(ABORT_NOT_IN_OD)
        obj = obj[subindex]
    return obj


def check_entry(od: ObjectDictionary, entry: int, receive: bool) -> None:
    """Abort (as the SDO server) a mapping entry that cannot go into this PDO."""
    if entry == 0:
        return
    index, subindex, bits = split_mapping_entry(entry)
    obj = mapped_object(od, index, subindex)
    if not obj.pdo_mappable or (receive and not obj.writable) or (not receive and not obj.readable):
        raise SdoAbortedError(ABORT_NOT_MAPPABLE)
    if bits != len(obj) or (bits, obj.data_type in _SIGNED) not in _FORMATS:
        raise SdoAbortedError(ABORT_INCOMPATIBLE)


def build_channel(
    od: ObjectDictionary,
    cob_word: int,
    transmission_type: int,
    entries: list[int],
    receive: bool,
    inhibit_100us: int = 0,
    event_ms: int = 0,
) -> PdoChannel | None:
    """The channel for a communication/mapping pair, or None while the PDO is invalid or empty."""
    if cob_word & PDO_INVALID or not entries:
        return None
    keys, fmt, bits_total = [], "<", 0
    for entry in entries:
        check_entry(od, entry, receive)
        index, subindex, bits = split_mapping_entry(entry)
        if entry == 0:
            continue
        obj = mapped_object(od, index, subindex)
        keys.append((index, subindex))
        fmt += _FORMATS[(bits, obj.data_type in _SIGNED)]
        bits_total += bits
    if bits_total > 64:
        raise SdoAbortedError(ABORT_PDO_TOO_LONG)
    return PdoChannel(
        cob_id=cob_word & 0x7FF,
        transmission_type=transmission_type,
        keys=tuple(keys),
        codec=struct.Struct(fmt),
        inhibit_s=inhibit_100us * 1e-4,
        event_s=event_ms * 1e-3,
    )


def check_mapping_count(od: ObjectDictionary, entries: list[int], receive: bool) -> None:
    """Sub 0 of a mapping object going to len(entries): every entry valid, at most 64 bits."""
    total = 0
    for entry in entries:
        check_entry(od, entry, receive)
        total += entry & 0xFF
    if total > 64:
        raise SdoAbortedError(ABORT_PDO_TOO_LONG)
