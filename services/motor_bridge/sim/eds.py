"""The simulated drive's EDS, generated from its object dictionary (`sim.dictionary`).

    python -m services.motor_bridge.sim.eds            # rewrite the shipped file
    python -m services.motor_bridge.sim.eds --check    # exit 1 when the shipped file is stale

The file describes the standard simulated drive (the variations of `sim.variant` change
power-up values, not the objects, except `reboot_on_request`'s manufacturer object 0x2001).
COB-IDs and the serial number are `$NODEID+...`, so one file serves every node id; canopen's
own `import_eds(path, node_id)` reads it back.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

from canopen import ObjectDictionary
from canopen.objectdictionary import ODVariable
from canopen.objectdictionary.eds import export_eds

from services.motor_bridge.sim.dictionary import drive_object_dictionary

EDS_PATH = Path(__file__).with_name("hybrid_arm_drive.eds")
_NODE = 1  # any: node-dependent values are written relative to $NODEID
# Fixed, so the file only changes when the dictionary does.
FILE_INFO = {
    "FileName": EDS_PATH.name,
    "FileVersion": 1,
    "FileRevision": 1,
    "EdsVersion": "4.0",
    "Description": "hybrid-arm simulated CiA 402 servo drive (generated: python -m "
    "services.motor_bridge.sim.eds)",
    "CreationDate": "12-17-2026",
    "CreationTime": "12:00PM",
    "CreatedBy": "hybrid-arm project",
    "ModificationDate": "12-17-2026",
    "ModificationTime": "12:00PM",
    "ModifiedBy": "hybrid-arm project",
}


def _members(od: ObjectDictionary):
    for index in od:
        obj = od[index]
        if isinstance(obj, ODVariable):
            yield obj
        else:
            yield from (obj[sub] for sub in obj)


def _raw(var: ODVariable) -> str | None:
    value = var.default
    if value is None or isinstance(value, str):
        return value
    if getattr(var, "relative", False):
        return f"$NODEID+0x{value - _NODE:X}"
    return str(value) if value < 0 else f"0x{value:X}"  # canopen's import reads "-3", not "0x-3"


def eds_text() -> str:
    od = drive_object_dictionary(_NODE)
    for var in _members(od):
        var.default_raw = _raw(var)
    out = io.StringIO()
    export_eds(od, out, file_info=dict(FILE_INFO))
    return out.getvalue().replace("\r\n", "\n")


def main() -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.motor_bridge.sim.eds", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--check", action="store_true", help="only compare with the shipped file")
    args = parser.parse_args()
    text = eds_text()
    if args.check:
        stale = not EDS_PATH.exists() or EDS_PATH.read_text() != text
        print(
            f"{EDS_PATH.name}: "
            f"{'stale: run python -m services.motor_bridge.sim.eds' if stale else 'up to date'}"
        )
        return 1 if stale else 0
    EDS_PATH.write_text(text)
    print(f"wrote {EDS_PATH.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
