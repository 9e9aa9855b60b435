"""The PDO mapping the bridge configures on its drives, shared by the bridge and its tests.

Actual values are in the drive's position/velocity units (encoder counts on the simulated
drive by default) and per mille of the rated torque; the conversion to SI lives with the axis
configuration. The simulated drive's own data (identity, object dictionary) lives in
`services/motor_bridge/sim/` (`sim.variant`, `sim.dictionary`); the names `VENDOR_ID`,
`PRODUCT_CODE`, `REVISION` and `drive_object_dictionary` are still importable from here, from
there, until the bridge takes identities from its configuration.
"""
from __future__ import annotations

from dataclasses import dataclass

from services.motor_bridge import cia402

PDO_INVALID = 1 << 31            # COB-ID bit 31: the PDO does not exist
SYNC_EVERY = 1                   # transmission type 1: TPDO on every SYNC, RPDO applied at the next
MAX_MAPPED = 8
SUPPORTED_DRIVE_MODES = 0x6502   # bit per mode; canopen's BaseNode402 reads it before op_mode
QUICK_STOP_DECELERATION = 0x6085
SUPPORTED_MODES_BITS = (1 << (cia402.Mode.HOMING - 1)) | (1 << (cia402.Mode.CSP - 1)) | (1 << (cia402.Mode.CSV - 1))

# The simulated drive's, kept importable from here for the bridge's current code (see above).
_MOVED_TO_SIM = {"VENDOR_ID": "variant", "PRODUCT_CODE": "variant", "REVISION": "variant",
                 "drive_object_dictionary": "dictionary"}


def __getattr__(name: str):
    # Imported on first use: the simulator imports this module, so not at import time.
    if name in _MOVED_TO_SIM:
        import importlib
        return getattr(importlib.import_module(f"services.motor_bridge.sim.{_MOVED_TO_SIM[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (0x16xx/0x1Axx sub 1..8): index << 16 | subindex << 8 | length in bits."""
    return index << 16 | subindex << 8 | bits


def split_mapping_entry(entry: int) -> tuple[int, int, int]:
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


# ------------------------------------------------------------------ the bridge's PDO mapping
CONTROLWORD_ENTRY = mapping_entry(cia402.CONTROLWORD, 0, 16)
TARGET_POSITION_ENTRY = mapping_entry(cia402.TARGET_POSITION, 0, 32)
TARGET_VELOCITY_ENTRY = mapping_entry(cia402.TARGET_VELOCITY, 0, 32)
STATUSWORD_ENTRY = mapping_entry(cia402.STATUSWORD, 0, 16)
POSITION_ACTUAL_ENTRY = mapping_entry(cia402.POSITION_ACTUAL, 0, 32)
TORQUE_ACTUAL_ENTRY = mapping_entry(cia402.TORQUE_ACTUAL, 0, 16)
VELOCITY_ACTUAL_ENTRY = mapping_entry(cia402.VELOCITY_ACTUAL, 0, 32)


@dataclass(frozen=True)
class PdoSpec:
    """One PDO as the master writes it: communication object, mapping object, COB-ID, entries."""

    comm_index: int
    map_index: int
    cob_id: int
    transmission_type: int
    entries: tuple[int, ...]

    @property
    def size_bytes(self) -> int:
        return sum(e & 0xFF for e in self.entries) // 8


RPDO1_CSP = (CONTROLWORD_ENTRY, TARGET_POSITION_ENTRY)      # 6 bytes
RPDO1_CSV = (CONTROLWORD_ENTRY, TARGET_VELOCITY_ENTRY)      # 6 bytes
TPDO1 = (STATUSWORD_ENTRY, POSITION_ACTUAL_ENTRY, TORQUE_ACTUAL_ENTRY)   # 8 bytes
TPDO2 = (VELOCITY_ACTUAL_ENTRY,)                            # 4 bytes, optional


def bridge_pdos(node_id: int, mode: str, map_velocity_actual: bool = False) -> tuple[PdoSpec, ...]:
    """The PDOs the bridge maps on one drive, all synchronous (transmission type 1)."""
    rpdo = RPDO1_CSV if mode == "csv" else RPDO1_CSP
    pdos = [PdoSpec(0x1400, 0x1600, 0x200 + node_id, SYNC_EVERY, rpdo),
            PdoSpec(0x1800, 0x1A00, 0x180 + node_id, SYNC_EVERY, TPDO1)]
    if map_velocity_actual:
        pdos.append(PdoSpec(0x1801, 0x1A01, 0x280 + node_id, SYNC_EVERY, TPDO2))
    return tuple(pdos)
