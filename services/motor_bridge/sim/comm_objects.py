"""The simulated drive's CiA 301 communication objects (0x1000-0x1A03).

Error register and history, SYNC and EMCY COB-IDs, device name and versions, consumer and
producer heartbeat, identity, four RPDOs and four TPDOs, and the variant's reboot object.
PDO1 carries the bridge's layout (protocol/pdo_layout.py) as its defaults; PDO2 is invalid until
the bridge maps it; PDO3/PDO4 are a typical drive's event-driven extras.
"""

from __future__ import annotations

from canopen import ObjectDictionary
from canopen.objectdictionary import (
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    VISIBLE_STRING,
    ODArray,
    ODRecord,
)

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import (
    EMCY_BASE,
    MAX_MAPPED,
    PDO_INVALID,
    RPDO1_BASE,
    RPDO1_CSP,
    RPDO1_CSV,
    RPDO2_BASE,
    RPDO3_BASE,
    RPDO4_BASE,
    RPDO_COMM,
    RPDO_MAP,
    SYNC_ID,
    SYNC_TRANSMISSION,
    TPDO1,
    TPDO1_BASE,
    TPDO2,
    TPDO2_BASE,
    TPDO3_BASE,
    TPDO4_BASE,
    TPDO_COMM,
    TPDO_MAP,
    mapping_entry,
)
from services.motor_bridge.sim import variant as _texts
from services.motor_bridge.sim.od_entries import od_record, od_var
from services.motor_bridge.sim.variant import DriveVariant

SYNC_COB_ID = SYNC_ID
ERROR_HISTORY = 0x1003
SYNC_COB_ID_OBJECT = 0x1005
DEVICE_NAME, HARDWARE_VERSION, SOFTWARE_VERSION = 0x1008, 0x1009, 0x100A
EMCY_COB_ID_OBJECT = 0x1014
CONSUMER_HEARTBEAT = 0x1016
# Manufacturer-specific (variant reboot_on_request): write REBOOT_SIGNATURE.
REBOOT_REQUEST = 0x2001
REBOOT_SIGNATURE = int.from_bytes(b"boot", "little")

ERROR_HISTORY_DEPTH = 8
CONSUMER_HEARTBEAT_ENTRIES = 4

# TPDO3: statusword + mode display, TPDO4: velocity actual; RPDO3: controlword + mode,
# RPDO4: target velocity. Event-driven (255) with the timers below when valid at power-up.
RPDO3 = (mapping_entry(cia402.CONTROLWORD, 0, 16), mapping_entry(cia402.MODES_OF_OPERATION, 0, 8))
RPDO4 = (mapping_entry(cia402.TARGET_VELOCITY, 0, 32),)
TPDO3 = (mapping_entry(cia402.STATUSWORD, 0, 16), mapping_entry(cia402.MODES_DISPLAY, 0, 8))
TPDO4 = (mapping_entry(cia402.VELOCITY_ACTUAL, 0, 32),)
EVENT_DRIVEN = 255
PDO34_INHIBIT_100US = 100  # 10 ms
PDO34_EVENT_TIMER_MS = (50, 100)  # TPDO3, TPDO4: at least 30 frames/s between them at rest


def _pdo_defaults(variant: DriveVariant) -> tuple:
    """(comm, map, COB-ID base, valid, entries, transmission type, event timer ms) per PDO."""
    on34 = variant.pdo34_valid
    timer3, timer4 = PDO34_EVENT_TIMER_MS
    return (
        (RPDO_COMM, RPDO_MAP, RPDO1_BASE, True, RPDO1_CSP, SYNC_TRANSMISSION, 0),
        (RPDO_COMM + 1, RPDO_MAP + 1, RPDO2_BASE, False, RPDO1_CSV, SYNC_TRANSMISSION, 0),
        (RPDO_COMM + 2, RPDO_MAP + 2, RPDO3_BASE, on34, RPDO3, EVENT_DRIVEN, 0),
        (RPDO_COMM + 3, RPDO_MAP + 3, RPDO4_BASE, on34, RPDO4, EVENT_DRIVEN, 0),
        (TPDO_COMM, TPDO_MAP, TPDO1_BASE, True, TPDO1, SYNC_TRANSMISSION, 0),
        (TPDO_COMM + 1, TPDO_MAP + 1, TPDO2_BASE, False, TPDO2, SYNC_TRANSMISSION, 0),
        (TPDO_COMM + 2, TPDO_MAP + 2, TPDO3_BASE, on34, TPDO3, EVENT_DRIVEN, timer3),
        (TPDO_COMM + 3, TPDO_MAP + 3, TPDO4_BASE, on34, TPDO4, EVENT_DRIVEN, timer4),
    )


def _pdo_objects(od: ObjectDictionary, node_id: int, variant: DriveVariant) -> None:
    for comm, mapping, base, valid, entries, tt, timer in _pdo_defaults(variant):
        kind, n = ("RPDO" if comm < 0x1800 else "TPDO"), comm & 0xFF
        cob_id = base + node_id | (0 if valid else PDO_INVALID)
        members = [
            od_var("COB-ID", comm, 1, UNSIGNED32, default=cob_id, relative=True),
            od_var("Transmission type", comm, 2, UNSIGNED8, default=tt),
        ]
        if kind == "TPDO":
            inhibit = PDO34_INHIBIT_100US if n >= 2 else 0
            members.append(od_var("Inhibit time", comm, 3, UNSIGNED16, default=inhibit))
        # RPDO: deadline monitoring
        members.append(od_var("Event timer", comm, 5, UNSIGNED16, default=timer))
        od_record(od, f"{kind}{n + 1} communication parameter", comm, members)
        rec = ODRecord(f"{kind}{n + 1} mapping parameter", mapping)
        rec.add_member(
            od_var("Number of mapped objects", mapping, 0, UNSIGNED8, default=len(entries))
        )
        for sub in range(1, MAX_MAPPED + 1):
            value = entries[sub - 1] if sub <= len(entries) else 0
            rec.add_member(od_var(f"Mapped object {sub}", mapping, sub, UNSIGNED32, default=value))
        od.add_object(rec)


def _error_objects(od: ObjectDictionary) -> None:
    od.add_object(
        od_var("Error register", cia402.ERROR_REGISTER, 0, UNSIGNED8, "ro", mappable=True)
    )
    fields = [
        od_var(f"Standard error field {k}", ERROR_HISTORY, k, UNSIGNED32, "ro")
        for k in range(1, ERROR_HISTORY_DEPTH + 1)
    ]
    od_record(od, "Pre-defined error field", ERROR_HISTORY, fields, cls=ODArray, count_access="rw")
    od[ERROR_HISTORY][0].name, od[ERROR_HISTORY][0].default = "Number of errors", 0


def _identity_objects(od: ObjectDictionary, node_id: int, variant: DriveVariant) -> None:
    index = cia402.IDENTITY
    od_record(
        od,
        "Identity object",
        index,
        [
            od_var("Vendor-ID", index, 1, UNSIGNED32, "ro", variant.vendor_id),
            od_var("Product code", index, 2, UNSIGNED32, "ro", variant.product_code),
            od_var("Revision number", index, 3, UNSIGNED32, "ro", variant.revision),
            od_var("Serial number", index, 4, UNSIGNED32, "ro", node_id, relative=True),
        ],
    )


def communication_objects(od: ObjectDictionary, node_id: int, variant: DriveVariant) -> None:
    """Add the CiA 301 objects of one simulated drive, in index order."""
    add, text = od.add_object, VISIBLE_STRING
    add(od_var("Device type", cia402.DEVICE_TYPE, 0, UNSIGNED32, "ro", cia402.DEVICE_TYPE_SERVO))
    _error_objects(od)
    add(od_var("COB-ID SYNC", SYNC_COB_ID_OBJECT, 0, UNSIGNED32, default=SYNC_COB_ID))
    add(od_var("Manufacturer device name", DEVICE_NAME, 0, text, "const", variant.name))
    hardware, software = _texts.HARDWARE_VERSION, _texts.SOFTWARE_VERSION
    add(od_var("Manufacturer hardware version", HARDWARE_VERSION, 0, text, "const", hardware))
    add(od_var("Manufacturer software version", SOFTWARE_VERSION, 0, text, "const", software))
    emcy = EMCY_BASE + node_id
    add(od_var("COB-ID EMCY", EMCY_COB_ID_OBJECT, 0, UNSIGNED32, default=emcy, relative=True))
    consumers = [
        od_var(f"Consumer heartbeat time {k}", CONSUMER_HEARTBEAT, k, UNSIGNED32)
        for k in range(1, CONSUMER_HEARTBEAT_ENTRIES + 1)
    ]
    od_record(od, "Consumer heartbeat time", CONSUMER_HEARTBEAT, consumers, cls=ODArray)
    add(od_var("Producer heartbeat time", cia402.HEARTBEAT_TIME, 0, UNSIGNED16))
    _identity_objects(od, node_id, variant)
    _pdo_objects(od, node_id, variant)
    if variant.reboot_on_request:
        add(od_var("Reboot request", REBOOT_REQUEST, 0, UNSIGNED32, "wo"))
