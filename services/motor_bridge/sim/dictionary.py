"""The simulated drive's object dictionary, built in code (the shipped EDS is generated from it).

CiA 301 communication objects (0x1000-0x1029: error field, SYNC/EMCY COB-IDs, consumer and
producer heartbeat, identity, four RPDOs and four TPDOs) and the CiA 402 objects this drive
implements. Values are in the drive's user units: raw encoder increments by default, or what
the factor group (0x608F/0x6091/0x6092) makes them (`variant.units = "factor_group"`).
COB-IDs that depend on the node id are marked `$NODEID+...` so the EDS is node independent.
"""
from __future__ import annotations

from canopen import ObjectDictionary
from canopen.objectdictionary import (INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32,
                                      VISIBLE_STRING, ODArray, ODRecord, ODVariable)

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import (EMCY_BASE, MAX_MAPPED, PDO_INVALID, RPDO1_BASE, RPDO1_CSP,
                                                       RPDO1_CSV, RPDO2_BASE, RPDO3_BASE, RPDO4_BASE, RPDO_COMM,
                                                       RPDO_MAP, SYNC_ID, SYNC_TRANSMISSION, TPDO1, TPDO1_BASE, TPDO2,
                                                       TPDO2_BASE, TPDO3_BASE, TPDO4_BASE, TPDO_COMM, TPDO_MAP,
                                                       mapping_entry)
from services.motor_bridge.sim import variant as _texts
from services.motor_bridge.sim.variant import STANDARD, DriveVariant, FactorGroup, factor_group

SYNC_COB_ID = SYNC_ID
ERROR_HISTORY = 0x1003
SYNC_COB_ID_OBJECT = 0x1005
DEVICE_NAME, HARDWARE_VERSION, SOFTWARE_VERSION = 0x1008, 0x1009, 0x100A
EMCY_COB_ID_OBJECT = 0x1014
CONSUMER_HEARTBEAT = 0x1016
REBOOT_REQUEST = 0x2001          # manufacturer-specific (variant reboot_on_request): write REBOOT_SIGNATURE
REBOOT_SIGNATURE = int.from_bytes(b"boot", "little")
ABORT_CONNECTION = 0x6007
PROFILE_DECELERATION = 0x6084
QUICK_STOP_DECELERATION = cia402.QUICK_STOP_DECELERATION
POSITION_ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT = 0x608F, 0x6091, 0x6092
SI_UNIT_POSITION, SI_UNIT_VELOCITY = 0x60A8, 0x60A9
INTERPOLATION_PERIOD = 0x60C2
SUPPORTED_DRIVE_MODES = 0x6502   # bit per mode; canopen's BaseNode402 reads it before op_mode

ERROR_HISTORY_DEPTH = 8
CONSUMER_HEARTBEAT_ENTRIES = 4
ABORT_CONNECTION_DEFAULT = 1     # CiA 402: fault signal
SUPPORTED_MODES_BITS = (1 << (cia402.Mode.HOMING - 1)) | (1 << (cia402.Mode.CSP - 1)) | (1 << (cia402.Mode.CSV - 1))

DEFAULT_FOLLOWING_ERROR_WINDOW = 10_000    # increments
DEFAULT_SWITCH_SEARCH_SPEED = 10_000       # increments/s
DEFAULT_ZERO_SEARCH_SPEED = 2_000          # increments/s
DEFAULT_HOMING_ACCELERATION = 1_000_000    # increments/s^2

# TPDO3: statusword + mode display, TPDO4: velocity actual; RPDO3: controlword + mode,
# RPDO4: target velocity. Event-driven (255) with the timers below when valid at power-up.
RPDO3 = (mapping_entry(cia402.CONTROLWORD, 0, 16), mapping_entry(cia402.MODES_OF_OPERATION, 0, 8))
RPDO4 = (mapping_entry(cia402.TARGET_VELOCITY, 0, 32),)
TPDO3 = (mapping_entry(cia402.STATUSWORD, 0, 16), mapping_entry(cia402.MODES_DISPLAY, 0, 8))
TPDO4 = (mapping_entry(cia402.VELOCITY_ACTUAL, 0, 32),)
EVENT_DRIVEN = 255
PDO34_INHIBIT_100US = 100        # 10 ms
PDO34_EVENT_TIMER_MS = (50, 100)  # TPDO3, TPDO4: at least 30 frames/s between them at rest


def _var(name: str, index: int, sub: int, data_type: int, access: str = "rw", default=0,
         mappable: bool = False, relative: bool = False) -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type, var.access_type, var.default, var.pdo_mappable = data_type, access, default, mappable
    if relative:                      # the EDS says $NODEID+base; the node's own value is base + id
        var.relative = True
    return var


def _record(od: ObjectDictionary, name: str, index: int, members: list[ODVariable], cls=ODRecord,
            count_access: str = "const") -> None:
    rec = cls(name, index)
    highest = max(m.subindex for m in members)
    rec.add_member(_var("Highest sub-index supported", index, 0, UNSIGNED8, count_access, highest))
    for m in members:
        rec.add_member(m)
    od.add_object(rec)


def _pdo_objects(od: ObjectDictionary, node_id: int, variant: DriveVariant) -> None:
    on34 = variant.pdo34_valid
    defaults = (  # (comm, map, COB-ID base, valid, entries, transmission type, event timer ms)
        # The bridge's layout (protocol/pdo_layout.py) as the defaults of PDO1; PDO2 invalid
        # until the bridge maps it; PDO3/PDO4 a typical drive's event-driven extras.
        (RPDO_COMM, RPDO_MAP, RPDO1_BASE, True, RPDO1_CSP, SYNC_TRANSMISSION, 0),
        (RPDO_COMM + 1, RPDO_MAP + 1, RPDO2_BASE, False, RPDO1_CSV, SYNC_TRANSMISSION, 0),
        (RPDO_COMM + 2, RPDO_MAP + 2, RPDO3_BASE, on34, RPDO3, EVENT_DRIVEN, 0),
        (RPDO_COMM + 3, RPDO_MAP + 3, RPDO4_BASE, on34, RPDO4, EVENT_DRIVEN, 0),
        (TPDO_COMM, TPDO_MAP, TPDO1_BASE, True, TPDO1, SYNC_TRANSMISSION, 0),
        (TPDO_COMM + 1, TPDO_MAP + 1, TPDO2_BASE, False, TPDO2, SYNC_TRANSMISSION, 0),
        (TPDO_COMM + 2, TPDO_MAP + 2, TPDO3_BASE, on34, TPDO3, EVENT_DRIVEN, PDO34_EVENT_TIMER_MS[0]),
        (TPDO_COMM + 3, TPDO_MAP + 3, TPDO4_BASE, on34, TPDO4, EVENT_DRIVEN, PDO34_EVENT_TIMER_MS[1]))
    for comm, mapping, base, valid, entries, tt, timer in defaults:
        kind, n = ("RPDO" if comm < 0x1800 else "TPDO"), comm & 0xFF
        members = [_var("COB-ID", comm, 1, UNSIGNED32, default=base + node_id | (0 if valid else PDO_INVALID),
                        relative=True),
                   _var("Transmission type", comm, 2, UNSIGNED8, default=tt)]
        if kind == "TPDO":
            inhibit = PDO34_INHIBIT_100US if n >= 2 else 0
            members.append(_var("Inhibit time", comm, 3, UNSIGNED16, default=inhibit))
        members.append(_var("Event timer", comm, 5, UNSIGNED16, default=timer))   # RPDO: deadline monitoring
        _record(od, f"{kind}{n + 1} communication parameter", comm, members)
        rec = ODRecord(f"{kind}{n + 1} mapping parameter", mapping)
        rec.add_member(_var("Number of mapped objects", mapping, 0, UNSIGNED8, default=len(entries)))
        for sub in range(1, MAX_MAPPED + 1):
            value = entries[sub - 1] if sub <= len(entries) else 0
            rec.add_member(_var(f"Mapped object {sub}", mapping, sub, UNSIGNED32, default=value))
        od.add_object(rec)


def _communication_objects(od: ObjectDictionary, node_id: int, variant: DriveVariant) -> None:
    add = od.add_object
    add(_var("Device type", cia402.DEVICE_TYPE, 0, UNSIGNED32, "ro", cia402.DEVICE_TYPE_SERVO))
    add(_var("Error register", cia402.ERROR_REGISTER, 0, UNSIGNED8, "ro", mappable=True))
    _record(od, "Pre-defined error field", ERROR_HISTORY, [
        _var(f"Standard error field {k}", ERROR_HISTORY, k, UNSIGNED32, "ro")
        for k in range(1, ERROR_HISTORY_DEPTH + 1)], cls=ODArray, count_access="rw")
    od[ERROR_HISTORY][0].name, od[ERROR_HISTORY][0].default = "Number of errors", 0
    add(_var("COB-ID SYNC", SYNC_COB_ID_OBJECT, 0, UNSIGNED32, default=SYNC_COB_ID))
    add(_var("Manufacturer device name", DEVICE_NAME, 0, VISIBLE_STRING, "const", variant.name))
    add(_var("Manufacturer hardware version", HARDWARE_VERSION, 0, VISIBLE_STRING, "const", _texts.HARDWARE_VERSION))
    add(_var("Manufacturer software version", SOFTWARE_VERSION, 0, VISIBLE_STRING, "const", _texts.SOFTWARE_VERSION))
    add(_var("COB-ID EMCY", EMCY_COB_ID_OBJECT, 0, UNSIGNED32, default=EMCY_BASE + node_id, relative=True))
    _record(od, "Consumer heartbeat time", CONSUMER_HEARTBEAT, [
        _var(f"Consumer heartbeat time {k}", CONSUMER_HEARTBEAT, k, UNSIGNED32)
        for k in range(1, CONSUMER_HEARTBEAT_ENTRIES + 1)], cls=ODArray)
    add(_var("Producer heartbeat time", cia402.HEARTBEAT_TIME, 0, UNSIGNED16))
    _record(od, "Identity object", cia402.IDENTITY, [
        _var("Vendor-ID", cia402.IDENTITY, 1, UNSIGNED32, "ro", variant.vendor_id),
        _var("Product code", cia402.IDENTITY, 2, UNSIGNED32, "ro", variant.product_code),
        _var("Revision number", cia402.IDENTITY, 3, UNSIGNED32, "ro", variant.revision),
        _var("Serial number", cia402.IDENTITY, 4, UNSIGNED32, "ro", node_id, relative=True)])
    _pdo_objects(od, node_id, variant)
    if variant.reboot_on_request:
        add(_var("Reboot request", REBOOT_REQUEST, 0, UNSIGNED32, "wo"))


def _factor_objects(od: ObjectDictionary, factors: FactorGroup) -> None:
    for index, name, (num, den), names in (
            (POSITION_ENCODER_RESOLUTION, "Position encoder resolution", factors.encoder,
             ("Encoder increments", "Motor revolutions")),
            (GEAR_RATIO, "Gear ratio", factors.gear, ("Motor revolutions", "Shaft revolutions")),
            (FEED_CONSTANT, "Feed constant", factors.feed, ("Feed", "Shaft revolutions"))):
        _record(od, name, index, [_var(names[0], index, 1, UNSIGNED32, default=num),
                                  _var(names[1], index, 2, UNSIGNED32, default=den)], cls=ODArray)
    od.add_object(_var("SI unit position", SI_UNIT_POSITION, 0, UNSIGNED32, "ro", factors.si_position))
    od.add_object(_var("SI unit velocity", SI_UNIT_VELOCITY, 0, UNSIGNED32, "ro", factors.si_velocity))


def _user(value: float, per_user: float) -> int:
    """A default in increments, in user units."""
    return max(1, round(value / per_user))


def _drive_objects(od: ObjectDictionary, variant: DriveVariant, factors: FactorGroup, cycle_s: float) -> None:
    add, per = od.add_object, factors.increments_per_user_unit
    add(_var("Abort connection option code", ABORT_CONNECTION, 0, INTEGER16, default=ABORT_CONNECTION_DEFAULT))
    add(_var("Error code", cia402.ERROR_CODE, 0, UNSIGNED16, "ro", mappable=True))
    add(_var("Controlword", cia402.CONTROLWORD, 0, UNSIGNED16, mappable=True))
    add(_var("Statusword", cia402.STATUSWORD, 0, UNSIGNED16, "ro", mappable=True))
    add(_var("Quick stop option code", cia402.QUICK_STOP_OPTION, 0, INTEGER16, default=variant.quick_stop_option))
    add(_var("Modes of operation", cia402.MODES_OF_OPERATION, 0, INTEGER8, default=int(cia402.Mode.CSP),
             mappable=True))
    add(_var("Modes of operation display", cia402.MODES_DISPLAY, 0, INTEGER8, "ro",
             int(cia402.Mode.CSP), mappable=True))
    add(_var("Position actual value", cia402.POSITION_ACTUAL, 0, INTEGER32, "ro", mappable=True))
    add(_var("Following error window", cia402.FOLLOWING_ERROR_WINDOW, 0, UNSIGNED32,
             default=_user(DEFAULT_FOLLOWING_ERROR_WINDOW, per)))
    add(_var("Velocity actual value", cia402.VELOCITY_ACTUAL, 0, INTEGER32, "ro", mappable=True))
    add(_var("Torque actual value", cia402.TORQUE_ACTUAL, 0, INTEGER16, "ro", mappable=True))
    add(_var("Target position", cia402.TARGET_POSITION, 0, INTEGER32, mappable=True))
    add(_var("Home offset", cia402.HOME_OFFSET, 0, INTEGER32))
    add(_var("Profile deceleration", PROFILE_DECELERATION, 0, UNSIGNED32))
    add(_var("Quick stop deceleration", QUICK_STOP_DECELERATION, 0, UNSIGNED32))
    _factor_objects(od, factors)
    add(_var("Homing method", cia402.HOMING_METHOD, 0, INTEGER8, default=max(variant.homing_methods)))
    _record(od, "Homing speeds", cia402.HOMING_SPEEDS, [
        _var("Speed during search for switch", cia402.HOMING_SPEEDS, 1, UNSIGNED32,
             default=_user(DEFAULT_SWITCH_SEARCH_SPEED, per)),
        _var("Speed during search for zero", cia402.HOMING_SPEEDS, 2, UNSIGNED32,
             default=_user(DEFAULT_ZERO_SEARCH_SPEED, per))], cls=ODArray)
    add(_var("Homing acceleration", cia402.HOMING_ACCELERATION, 0, UNSIGNED32,
             default=_user(DEFAULT_HOMING_ACCELERATION, per)))
    add(_var("Velocity offset", cia402.VELOCITY_OFFSET, 0, INTEGER32, mappable=True))
    value, index = interpolation_period(cycle_s)
    _record(od, "Interpolation time period", INTERPOLATION_PERIOD, [
        _var("Interpolation time period value", INTERPOLATION_PERIOD, 1, UNSIGNED8, default=value),
        _var("Interpolation time index", INTERPOLATION_PERIOD, 2, INTEGER8, default=index)])
    add(_var("Target velocity", cia402.TARGET_VELOCITY, 0, INTEGER32, mappable=True))
    add(_var("Supported drive modes", SUPPORTED_DRIVE_MODES, 0, UNSIGNED32, "ro", SUPPORTED_MODES_BITS))


def interpolation_period(cycle_s: float) -> tuple[int, int]:
    """0x60C2 as (value, power of ten): the coarsest exponent (0 down to -6) that states the
    period exactly in a byte, else the finest that fits (2 ms: 2 x 10^-3 s)."""
    for index in range(0, -7, -1):
        value = round(cycle_s / 10.0 ** index)
        if 1 <= value <= 255 and abs(value * 10.0 ** index - cycle_s) < 1e-9:
            return value, index
    for index in range(-6, 1):
        value = round(cycle_s / 10.0 ** index)
        if value <= 255:
            return max(value, 1), index
    return 255, 0


def drive_object_dictionary(node_id: int, variant: DriveVariant = STANDARD, *, factors: FactorGroup | None = None,
                            cycle_s: float = 0.002) -> ObjectDictionary:
    """The object dictionary of one simulated CiA 402 servo drive with this node id."""
    od = ObjectDictionary()
    od.node_id = node_id
    info = od.device_information
    info.vendor_number, info.product_number, info.revision_number = (variant.vendor_id, variant.product_code,
                                                                     variant.revision)
    info.product_name, info.vendor_name = variant.name, "hybrid-arm project"
    info.nr_of_RXPDO = info.nr_of_TXPDO = 4
    info.granularity, info.simple_boot_up_slave = 8, True
    info.allowed_baudrates = {125_000, 250_000, 500_000, 1_000_000}
    _communication_objects(od, node_id, variant)
    _drive_objects(od, variant, factors or factor_group(variant, "", 1.0), cycle_s)
    return od
