"""The simulated drive's object dictionary, built in code (the shipped EDS is generated from it).

CiA 301 communication objects (0x1000-0x1029: error field, SYNC/EMCY COB-IDs, consumer and
producer heartbeat, identity, four RPDOs and four TPDOs: `comm_objects.py`) and the CiA 402
objects this drive implements (here, as tables by group). Values are in the drive's user units:
raw encoder increments by default, or what the factor group (0x608F/0x6091/0x6092) makes them
(`variant.units = "factor_group"`). COB-IDs that depend on the node id are marked `$NODEID+...`
so the EDS is node independent.
"""

from __future__ import annotations

from canopen import ObjectDictionary
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER16,
    INTEGER32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODArray,
)

from services.motor_bridge.protocol import cia402
from services.motor_bridge.sim.comm_objects import communication_objects
from services.motor_bridge.sim.od_entries import od_record, od_var, od_variables
from services.motor_bridge.sim.variant import STANDARD, DriveVariant, FactorGroup, factor_group

ABORT_CONNECTION = 0x6007
PROFILE_DECELERATION = 0x6084
QUICK_STOP_DECELERATION = cia402.QUICK_STOP_DECELERATION
POSITION_ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT = 0x608F, 0x6091, 0x6092
SI_UNIT_POSITION, SI_UNIT_VELOCITY = 0x60A8, 0x60A9
INTERPOLATION_PERIOD = 0x60C2
SUPPORTED_DRIVE_MODES = 0x6502  # bit per mode; canopen's BaseNode402 reads it before op_mode

ABORT_CONNECTION_DEFAULT = 1  # CiA 402: fault signal
SUPPORTED_MODES_BITS = (
    (1 << (cia402.Mode.HOMING - 1)) | (1 << (cia402.Mode.CSP - 1)) | (1 << (cia402.Mode.CSV - 1))
)

DEFAULT_FOLLOWING_ERROR_WINDOW = 10_000  # increments
DEFAULT_SWITCH_SEARCH_SPEED = 10_000  # increments/s
DEFAULT_ZERO_SEARCH_SPEED = 2_000  # increments/s
DEFAULT_HOMING_ACCELERATION = 1_000_000  # increments/s^2


def _user(value: float, per_user: float) -> int:
    """A default in increments, in user units."""
    return max(1, round(value / per_user))


def _control_objects(od: ObjectDictionary, variant: DriveVariant, per: float) -> None:
    """0x6007-0x6085: the state machine, the mode, the actual values and the targets."""
    csp = int(cia402.Mode.CSP)
    window = _user(DEFAULT_FOLLOWING_ERROR_WINDOW, per)
    # (name, index, data type, access, default, PDO-mappable)
    od_variables(
        od,
        (
            ("Abort connection option code", ABORT_CONNECTION, INTEGER16, "rw",
             ABORT_CONNECTION_DEFAULT, False),
            ("Error code", cia402.ERROR_CODE, UNSIGNED16, "ro", 0, True),
            ("Controlword", cia402.CONTROLWORD, UNSIGNED16, "rw", 0, True),
            ("Statusword", cia402.STATUSWORD, UNSIGNED16, "ro", 0, True),
            ("Quick stop option code", cia402.QUICK_STOP_OPTION, INTEGER16, "rw",
             variant.quick_stop_option, False),
            ("Modes of operation", cia402.MODES_OF_OPERATION, INTEGER8, "rw", csp, True),
            ("Modes of operation display", cia402.MODES_DISPLAY, INTEGER8, "ro", csp, True),
            ("Position actual value", cia402.POSITION_ACTUAL, INTEGER32, "ro", 0, True),
            ("Following error window", cia402.FOLLOWING_ERROR_WINDOW, UNSIGNED32, "rw", window,
             False),
            ("Velocity actual value", cia402.VELOCITY_ACTUAL, INTEGER32, "ro", 0, True),
            ("Torque actual value", cia402.TORQUE_ACTUAL, INTEGER16, "ro", 0, True),
            ("Target position", cia402.TARGET_POSITION, INTEGER32, "rw", 0, True),
            ("Home offset", cia402.HOME_OFFSET, INTEGER32, "rw", 0, False),
            ("Profile deceleration", PROFILE_DECELERATION, UNSIGNED32, "rw", 0, False),
            ("Quick stop deceleration", QUICK_STOP_DECELERATION, UNSIGNED32, "rw", 0, False),
        ),
    )  # fmt: skip


def _factor_objects(od: ObjectDictionary, factors: FactorGroup) -> None:
    """0x608F-0x60A9: the factor group and the SI units it makes."""
    for index, name, (num, den), names in (
        (POSITION_ENCODER_RESOLUTION, "Position encoder resolution", factors.encoder,
         ("Encoder increments", "Motor revolutions")),
        (GEAR_RATIO, "Gear ratio", factors.gear, ("Motor revolutions", "Shaft revolutions")),
        (FEED_CONSTANT, "Feed constant", factors.feed, ("Feed", "Shaft revolutions")),
    ):  # fmt: skip
        members = [
            od_var(names[0], index, 1, UNSIGNED32, default=num),
            od_var(names[1], index, 2, UNSIGNED32, default=den),
        ]
        od_record(od, name, index, members, cls=ODArray)
    od_variables(
        od,
        (
            ("SI unit position", SI_UNIT_POSITION, UNSIGNED32, "ro", factors.si_position, False),
            ("SI unit velocity", SI_UNIT_VELOCITY, UNSIGNED32, "ro", factors.si_velocity, False),
        ),
    )


def _homing_objects(od: ObjectDictionary, variant: DriveVariant, per: float) -> None:
    """0x6098-0x609A: method, speeds, acceleration."""
    method = max(variant.homing_methods)
    od.add_object(od_var("Homing method", cia402.HOMING_METHOD, 0, INTEGER8, default=method))
    speeds = cia402.HOMING_SPEEDS
    switch_speed = _user(DEFAULT_SWITCH_SEARCH_SPEED, per)
    zero_speed = _user(DEFAULT_ZERO_SEARCH_SPEED, per)
    members = [
        od_var("Speed during search for switch", speeds, 1, UNSIGNED32, default=switch_speed),
        od_var("Speed during search for zero", speeds, 2, UNSIGNED32, default=zero_speed),
    ]
    od_record(od, "Homing speeds", speeds, members, cls=ODArray)
    acceleration = _user(DEFAULT_HOMING_ACCELERATION, per)
    index = cia402.HOMING_ACCELERATION
    od.add_object(od_var("Homing acceleration", index, 0, UNSIGNED32, default=acceleration))


def _motion_objects(od: ObjectDictionary, cycle_s: float) -> None:
    """0x60B1-0x6502: velocity offset, interpolation period, target velocity, supported modes."""
    velocity_offset = ("Velocity offset", cia402.VELOCITY_OFFSET, INTEGER32, "rw", 0, True)
    od_variables(od, (velocity_offset,))
    value, power = interpolation_period(cycle_s)
    index = INTERPOLATION_PERIOD
    members = [
        od_var("Interpolation time period value", index, 1, UNSIGNED8, default=value),
        od_var("Interpolation time index", index, 2, INTEGER8, default=power),
    ]
    od_record(od, "Interpolation time period", index, members)
    od_variables(
        od,
        (
            ("Target velocity", cia402.TARGET_VELOCITY, INTEGER32, "rw", 0, True),
            ("Supported drive modes", SUPPORTED_DRIVE_MODES, UNSIGNED32, "ro",
             SUPPORTED_MODES_BITS, False),
        ),
    )  # fmt: skip


def _drive_objects(
    od: ObjectDictionary, variant: DriveVariant, factors: FactorGroup, cycle_s: float
) -> None:
    per = factors.increments_per_user_unit
    _control_objects(od, variant, per)
    _factor_objects(od, factors)
    _homing_objects(od, variant, per)
    _motion_objects(od, cycle_s)


def interpolation_period(cycle_s: float) -> tuple[int, int]:
    """0x60C2 as (value, power of ten): the coarsest exponent (0 down to -6) that states the
    period exactly in a byte, else the finest that fits (2 ms: 2 x 10^-3 s)."""
    for index in range(0, -7, -1):
        value = round(cycle_s / 10.0**index)
        if 1 <= value <= 255 and abs(value * 10.0**index - cycle_s) < 1e-9:
            return value, index
    for index in range(-6, 1):
        value = round(cycle_s / 10.0**index)
        if value <= 255:
            return max(value, 1), index
    return 255, 0


def drive_object_dictionary(
    node_id: int,
    variant: DriveVariant = STANDARD,
    *,
    factors: FactorGroup | None = None,
    cycle_s: float = 0.002,
) -> ObjectDictionary:
    """The object dictionary of one simulated CiA 402 servo drive with this node id."""
    od = ObjectDictionary()
    od.node_id = node_id
    info = od.device_information
    info.vendor_number = variant.vendor_id
    info.product_number, info.revision_number = variant.product_code, variant.revision
    info.product_name, info.vendor_name = variant.name, "hybrid-arm project"
    info.nr_of_RXPDO = info.nr_of_TXPDO = 4
    info.granularity, info.simple_boot_up_slave = 8, True
    info.allowed_baudrates = {125_000, 250_000, 500_000, 1_000_000}
    communication_objects(od, node_id, variant)
    _drive_objects(od, variant, factors or factor_group(variant, "", 1.0), cycle_s)
    return od
