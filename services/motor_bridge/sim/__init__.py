"""Simulated CiA 402 servo drives for the motor bridge: CANopen on any python-can bus.

`SimDrives(config)` puts the arm's six drives on one bus; `SimDrive` is one drive, with the
fault-injection methods the bridge's arm/sim/** queryables call. Each is a standard CiA 301 /
CiA 402 drive (docs/motor_bridge_sim.md); `DriveVariant` makes one unlike the others.
"""

from services.motor_bridge.sim.drive import SimDrive
from services.motor_bridge.sim.drives import SimDrives, sim_drive
from services.motor_bridge.sim.physics import AxisParams, AxisPhysics, Drive
from services.motor_bridge.sim.variant import DriveVariant, load_variants, variant_from_dict

__all__ = [
    "AxisParams",
    "AxisPhysics",
    "Drive",
    "DriveVariant",
    "SimDrive",
    "SimDrives",
    "load_variants",
    "sim_drive",
    "variant_from_dict",
]
