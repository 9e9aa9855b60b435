"""The objects of a drive the bridge's start-up and cycle use: their names (for messages) and
the list an axis' EDS must hold (`required_objects`, checked when the configuration loads and by
`armctl can check`). Pure: from the one PDO layout and the CiA 402 indices.
"""

from __future__ import annotations

from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.pdo_layout import PdoLayout, axis_layout

NAMES = {
    0x1000: "device type",
    0x1008: "device name",
    0x1016: "consumer heartbeat time",
    0x1017: "producer heartbeat time",
    0x1018: "identity",
    0x6007: "abort connection option code",
    0x605A: "quick stop option code",
    0x6085: "quick stop deceleration",
    0x6060: "modes of operation",
    0x6061: "modes of operation display",
    0x6098: "homing method",
    0x607C: "home offset",
    0x6099: "homing speeds",
    0x60C2: "interpolation period",
    0x6040: "controlword",
    0x6041: "statusword",
    0x6064: "position actual value",
    0x6077: "torque actual value",
    0x607A: "target position",
    0x60FF: "target velocity",
    0x60B1: "velocity offset",
    0x606C: "velocity actual value",
    0x60A8: "SI unit position",
    0x60A9: "SI unit velocity",
}


def layout_for(axis, cycle) -> PdoLayout:
    """The PDOs the bridge maps on this drive (protocol/pdo_layout.py)."""
    return axis_layout(axis, cycle)


def required_objects(axis, cycle) -> list[tuple[int, int, str]]:
    """(index, subindex, what) of every object the start-up and the cycle need on this drive:
    an axis' EDS must list them all."""
    out = [(cia402.DEVICE_TYPE, 0, "device type"), (cia402.IDENTITY, 1, "vendor id")]
    for spec in layout_for(axis, cycle).mapped:
        comm, mapping, entries = spec.comm_index, spec.map_index, spec.entries
        out += [(comm, 1, "PDO COB-ID"), (comm, 2, "transmission type")]
        out += [(mapping, sub, "PDO mapping") for sub in range(len(entries) + 1)]
        out += [(e >> 16, (e >> 8) & 0xFF, NAMES.get(e >> 16, "mapped object")) for e in entries]
    out += [
        (i, 0, NAMES[i])
        for i in (
            cia402.MODES_OF_OPERATION,
            cia402.MODES_DISPLAY,
            cia402.QUICK_STOP_OPTION,
            cia402.ABORT_CONNECTION,
            cia402.HOMING_METHOD,
            cia402.HOME_OFFSET,
            cia402.HEARTBEAT_TIME,
        )
    ]
    out += [
        (cia402.HOMING_SPEEDS, 1, "homing speed (switch)"),
        (cia402.HOMING_SPEEDS, 2, "homing speed (zero)"),
        (cia402.CONSUMER_HEARTBEAT, 1, "consumer heartbeat time"),
    ]
    if axis.drive.interpolation_period:
        out += [
            (cia402.INTERPOLATION_PERIOD, 1, "interpolation period"),
            (cia402.INTERPOLATION_PERIOD, 2, "interpolation period exponent"),
        ]
    if axis.quick_stop_deceleration is not None:
        out.append((cia402.QUICK_STOP_DECELERATION, 0, NAMES[cia402.QUICK_STOP_DECELERATION]))
    out += [(w.index, w.subindex, "commissioning write") for w in axis.drive.commissioning]
    return out
