"""`armctl can check`, the drive itself: one axis's report, its SDO reads, and the checks of
what the drive is (CiA 402, identity, the objects the start-up needs) and its state now.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import canopen

from armctl.can_bus import Master
from armctl.can_codec import CIA402_PROFILE, device_type_text, emcy_text
from services.motor_bridge.config import AxisConfig, BridgeConfig
from services.motor_bridge.protocol import cia402
from services.motor_bridge.protocol.drive_objects import required_objects

IDENTITY_FIELDS = {1: "vendor", 2: "product", 3: "revision", 4: "serial"}
MISSING_ABORTS = (0x0602_0000, 0x0609_0011)  # object / subindex does not exist
LEVELS = ("ok", "info", "warn", "block")


@dataclass
class Finding:
    level: str
    object: str  # "0x1018:1", or "" for the node as a whole
    message: str


@dataclass
class AxisReport:
    axis: str
    node: int
    findings: list[Finding] = field(default_factory=list)

    def add(self, level: str, obj: str, message: str) -> None:
        self.findings.append(Finding(level, obj, message))

    @property
    def blocked(self) -> bool:
        return any(f.level == "block" for f in self.findings)


class Absent(Exception):
    """The object does not exist on the drive (or the drive did not answer for it)."""


class AxisReader:
    """One axis's SDO reads and the report its checks add to."""

    def __init__(self, master: Master, axis: AxisConfig, config: BridgeConfig):
        self.master, self.axis, self.config = master, axis, config
        self.report = AxisReport(axis.name, axis.node_id)

    def read(self, index: int, sub: int, fmt: str = "<I"):
        try:
            data = self.master.upload(self.axis.node_id, index, sub)
        except canopen.SdoAbortedError as exc:
            raise Absent(f"0x{index:04X}:{sub}: {exc}") from None
        except canopen.SdoCommunicationError as exc:
            raise Absent(f"0x{index:04X}:{sub}: no answer ({exc})") from None
        if fmt == "str":
            return data.rstrip(b"\0").decode("utf-8", errors="replace")
        size = struct.calcsize(fmt)
        if len(data) < size:
            raise Absent(f"0x{index:04X}:{sub}: {len(data)} bytes, expected {size}")
        return struct.unpack_from(fmt, data)[0]


class DriveChecks(AxisReader):
    """What the drive is and its state now."""

    def device_type(self) -> bool:
        add, nid = self.report.add, self.axis.node_id
        try:
            value = self.read(cia402.DEVICE_TYPE, 0)
        except Absent as exc:
            add(
                "block",
                "0x1000",
                f"node {nid} answers nothing ({exc}): is the drive powered, its node id set "
                f"to {nid}, the bit rate right?",
            )
            return False
        if value & 0xFFFF != CIA402_PROFILE:
            add(
                "block",
                "0x1000",
                f"device type 0x{value:08X} ({device_type_text(value)}) is not a CiA 402 drive",
            )
            return False
        add("ok", "0x1000", f"device type 0x{value:08X}: {device_type_text(value)}")
        return True

    def identity(self) -> None:
        """0x1018 against axes.NAME.identity where given (the bridge enforces it), 0x1008 shown."""
        add, expected = self.report.add, self.axis.drive.expected_identity
        seen = {}
        for sub, name in IDENTITY_FIELDS.items():
            try:
                seen[sub] = self.read(cia402.IDENTITY, sub)
            except Absent as exc:
                add(
                    "block" if sub in expected or sub == 1 else "info",
                    f"0x1018:{sub}",
                    f"{name} unreadable: {exc}",
                )
        shown = ", ".join(f"{IDENTITY_FIELDS[k]} 0x{v:X}" for k, v in seen.items())
        wrong = [
            f"{IDENTITY_FIELDS[k]} 0x{seen[k]:X}, expected 0x{v:X}"
            for k, v in expected.items()
            if k in seen and seen[k] != v
        ]
        if wrong:
            add(
                "block",
                "0x1018",
                f"identity differs from axes.{self.axis.name}.identity: " + "; ".join(wrong),
            )
        else:
            add(
                "ok",
                "0x1018",
                shown
                + (
                    " (as configured)"
                    if expected
                    else " (no identity configured: any CiA 402 drive is accepted)"
                ),
            )
        try:
            add("info", "0x1008", f"name {self.read(cia402.DEVICE_NAME, 0, 'str')!r}")
        except Absent:
            pass

    def objects(self) -> None:
        """Every object the start-up writes or reads, and the cycle maps, must exist."""
        missing, odd = [], []
        for index, sub, what in required_objects(self.axis, self.config.cycle):
            try:
                self.master.upload(self.axis.node_id, index, sub)
            except canopen.SdoAbortedError as exc:
                if exc.code in MISSING_ABORTS:
                    missing.append(f"0x{index:04X}:{sub} ({what})")
                elif exc.code != 0x0601_0001:  # write-only: it exists
                    odd.append(f"0x{index:04X}:{sub} ({what}): {exc}")
            except canopen.SdoCommunicationError:
                odd.append(f"0x{index:04X}:{sub} ({what}): no answer")
        if missing:
            self.report.add(
                "block", "", "the start-up needs objects the drive lacks: " + ", ".join(missing)
            )
        for problem in odd:
            self.report.add("warn", "", f"cannot read {problem}")
        if not missing and not odd:
            self.report.add("ok", "", "every object the start-up writes, reads or maps exists")

    def state(self) -> None:
        add = self.report.add
        try:
            sw = self.read(cia402.STATUSWORD, 0, "<H")
        except Absent as exc:
            add("block", "0x6041", f"statusword unreadable: {exc}")
            return
        name = cia402.state_from_statusword(sw)
        if name == cia402.OPERATION_ENABLED:
            add(
                "warn",
                "0x6041",
                f"statusword 0x{sw:04X}: {name} now: another master is driving this axis",
            )
        elif name in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE):
            try:
                code = self.read(cia402.ERROR_CODE, 0, "<H")
                why = f"error code 0x{code:04X} {emcy_text(code)}"
            except Absent:
                why = "no 0x603F"
            add(
                "warn",
                "0x6041",
                f"statusword 0x{sw:04X}: {name} ({why}); the bridge resets it on enable",
            )
        else:
            add("ok", "0x6041", f"statusword 0x{sw:04X}: {name}")
