"""The one PDO layout: what the bridge maps on every drive, and every fact derived from it.

The bridge's start-up writes it (io/startup.py), the hardware dispatches frames by its COB-IDs
(io/hardware.py), the bus-load budget counts its frame sizes (protocol/busload.py), the
simulated drive serves it as its defaults (sim/dictionary.py) and the tests check it. Change a
mapping here and all of them follow. Pure, no I/O.

COB-IDs are CiA 301's pre-defined connection set (base + node id). All bridge PDOs are
synchronous: transmission type 1 (a TPDO on every SYNC, an RPDO applied at the next SYNC).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from services.motor_bridge.protocol import cia402

# ---------------------------------------------------------------- COB-IDs (pre-defined set)
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
RPDO2_BASE = 0x300
TPDO3_BASE, RPDO3_BASE, TPDO4_BASE, RPDO4_BASE = 0x380, 0x400, 0x480, 0x500
HEARTBEAT_BASE = 0x700
FUNCTION_MASK, NODE_MASK = 0x780, 0x07F

PDO_INVALID = 1 << 31  # COB-ID bit 31: the PDO does not exist
SYNC_TRANSMISSION = 1  # TPDO on every SYNC; RPDO applied at the next SYNC
MAX_MAPPED = 8  # mapping entries per PDO (sub 1..8)

# Communication / mapping parameter objects of PDO n (n = 1..4).
RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
#: PDO3/PDO4 the bridge does not use: disabled at start-up, so nothing else is sent.
UNUSED_PDO_COMMS = (RPDO_COMM + 2, RPDO_COMM + 3, TPDO_COMM + 2, TPDO_COMM + 3)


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


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx/0x1Axx sub 1..8): index << 16 | subindex << 8 | bits."""
    if not (0 <= index <= 0xFFFF and 0 <= subindex <= 0xFF and 1 <= bits <= 64):
        raise ValueError(
            f"mapping entry: index 0..0xFFFF, subindex 0..0xFF, bits 1..64; got "
            f"({index:#x}, {subindex}, {bits})"
        )
    return index << 16 | subindex << 8 | bits


def split_mapping_entry(entry: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a mapping entry."""
    if not 0 <= entry <= 0xFFFFFFFF:
        raise ValueError(f"mapping entry: expected a U32, got {entry}")
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


def split_cob_id(can_id: int) -> tuple[int, int]:
    """(function base, node id): 0x183 -> (0x180, 3); SYNC is (0x080, 0), EMCY (0x080, node)."""
    return can_id & FUNCTION_MASK, can_id & NODE_MASK


# ---------------------------------------------------------------- the bridge's mapping
CONTROLWORD_ENTRY = mapping_entry(cia402.CONTROLWORD, 0, 16)
TARGET_POSITION_ENTRY = mapping_entry(cia402.TARGET_POSITION, 0, 32)
TARGET_VELOCITY_ENTRY = mapping_entry(cia402.TARGET_VELOCITY, 0, 32)
VELOCITY_OFFSET_ENTRY = mapping_entry(cia402.VELOCITY_OFFSET, 0, 32)
STATUSWORD_ENTRY = mapping_entry(cia402.STATUSWORD, 0, 16)
POSITION_ACTUAL_ENTRY = mapping_entry(cia402.POSITION_ACTUAL, 0, 32)
TORQUE_ACTUAL_ENTRY = mapping_entry(cia402.TORQUE_ACTUAL, 0, 16)
VELOCITY_ACTUAL_ENTRY = mapping_entry(cia402.VELOCITY_ACTUAL, 0, 32)

RPDO1_CSP = (CONTROLWORD_ENTRY, TARGET_POSITION_ENTRY)
RPDO1_CSV = (CONTROLWORD_ENTRY, TARGET_VELOCITY_ENTRY)
RPDO2 = (VELOCITY_OFFSET_ENTRY,)  # CSP axes, only with cycle.velocity_offset
TPDO1 = (STATUSWORD_ENTRY, POSITION_ACTUAL_ENTRY, TORQUE_ACTUAL_ENTRY)
TPDO2 = (VELOCITY_ACTUAL_ENTRY,)  # only with cycle.map_velocity_actual


def size_bytes(entries: tuple[int, ...]) -> int:
    return sum(e & 0xFF for e in entries) // 8


# Frame sizes for the bus-load arithmetic and the cycle's frame counts.
RPDO1_BYTES = size_bytes(RPDO1_CSP)
assert RPDO1_BYTES == size_bytes(RPDO1_CSV), "RPDO1 is one size in either mode"
RPDO2_BYTES = size_bytes(RPDO2)
TPDO1_BYTES = size_bytes(TPDO1)
TPDO2_BYTES = size_bytes(TPDO2)
SYNC_BYTES = 0
HEARTBEAT_BYTES = 1


@dataclass(frozen=True)
class PdoSpec:
    """One PDO as the master writes it: communication object, mapping object, COB-ID, entries."""

    comm_index: int
    map_index: int
    cob_id: int
    entries: tuple[int, ...]
    transmission_type: int = SYNC_TRANSMISSION

    @property
    def size_bytes(self) -> int:
        return size_bytes(self.entries)


@dataclass(frozen=True)
class PdoLayout:
    """The PDOs the bridge maps on one drive; None where that PDO is disabled."""

    rpdo1: PdoSpec
    rpdo2: PdoSpec | None
    tpdo1: PdoSpec
    tpdo2: PdoSpec | None

    @property
    def mapped(self) -> tuple[PdoSpec, ...]:
        return tuple(p for p in (self.rpdo1, self.rpdo2, self.tpdo1, self.tpdo2) if p is not None)

    @property
    def disabled_comms(self) -> tuple[int, ...]:
        """Communication objects to make invalid: the second PDOs when unused, PDO3/PDO4."""
        unused = [
            comm
            for comm, spec in ((RPDO_COMM + 1, self.rpdo2), (TPDO_COMM + 1, self.tpdo2))
            if spec is None
        ]
        return (*unused, *UNUSED_PDO_COMMS)


def layout_for(
    node_id: int, mode: str, velocity_offset: bool = False, map_velocity_actual: bool = False
) -> PdoLayout:
    """The layout of one drive: `mode` "csp" or "csv"; RPDO2 (velocity offset) on CSP axes with
    cycle.velocity_offset; TPDO2 (velocity actual) with cycle.map_velocity_actual."""
    offset = velocity_offset and mode == "csp"
    return PdoLayout(
        rpdo1=PdoSpec(
            RPDO_COMM, RPDO_MAP, RPDO1_BASE + node_id, RPDO1_CSV if mode == "csv" else RPDO1_CSP
        ),
        rpdo2=PdoSpec(RPDO_COMM + 1, RPDO_MAP + 1, RPDO2_BASE + node_id, RPDO2) if offset else None,
        tpdo1=PdoSpec(TPDO_COMM, TPDO_MAP, TPDO1_BASE + node_id, TPDO1),
        tpdo2=PdoSpec(TPDO_COMM + 1, TPDO_MAP + 1, TPDO2_BASE + node_id, TPDO2)
        if map_velocity_actual
        else None,
    )


def axis_layout(axis, cycle) -> PdoLayout:
    """layout_for with an AxisConfig and a CycleConfig."""
    return layout_for(axis.node_id, axis.mode, cycle.velocity_offset, cycle.map_velocity_actual)
