"""`armctl can check`: each configured axis of bridge.toml against the drive at its node id,
over SDO uploads only, before anything moves: what would block the bridge's start-up.

Levels: `ok`; `info` (shown, harmless); `warn` (the bridge may start, but look: e.g. a unit
the bridge does not assume, no master watchdog object); `block` (the start-up will refuse, or
the axis cannot work: no answer, not CiA 402, another identity than configured, the mode or
the homing method not supported, no heartbeat producer). Any `block`: exit status 1.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import canopen

from armctl.can_bus import Master, bus_args, open_bus, probe
from armctl.can_codec import CIA402_PROFILE, device_type_text, emcy_text, si_unit_text, supported_modes_text
from services.motor_bridge.protocol import cia402
from services.motor_bridge.commissioning import unit_mismatch
from services.motor_bridge.config import AxisConfig, BridgeConfig, load_bridge_config
from services.motor_bridge.protocol.drive_objects import required_objects

MODE_NUMBER = {"csp": 8, "csv": 9}
HOMING_MODE = 6
IDENTITY_FIELDS = {1: "vendor", 2: "product", 3: "revision", 4: "serial"}
MISSING_ABORTS = (0x0602_0000, 0x0609_0011)     # object / subindex does not exist
QUICK_STOP_OPTIONS = {0: "disable drive function", 1: "slow down ramp, then SWITCH ON DISABLED",
                      2: "quick stop ramp, then SWITCH ON DISABLED", 3: "current limit, then SWITCH ON DISABLED",
                      4: "voltage limit, then SWITCH ON DISABLED", 5: "slow down ramp, stay QUICK STOP ACTIVE",
                      6: "quick stop ramp, stay QUICK STOP ACTIVE", 7: "current limit, stay QUICK STOP ACTIVE",
                      8: "voltage limit, stay QUICK STOP ACTIVE"}
ABORT_CONNECTION = {0: "no action", 1: "fault", 2: "disable voltage", 3: "quick stop"}
INTERPOLATION_PERIOD = 0x60C2
LEVELS = ("ok", "info", "warn", "block")


def add_check_parser(csub, flags) -> None:
    check = csub.add_parser("check", parents=[flags], help="each configured axis against its drive: identity, units, "
                                                           "modes (0x6502), homing methods; what blocks start-up")
    check.add_argument("--axes", help="only these axes, comma separated (default all of bridge.toml)")
    check.add_argument("--timeout", type=float, default=300.0, metavar="MS", help="SDO answer timeout (default 300)")


@dataclass
class Finding:
    level: str
    object: str            # "0x1018:1", or "" for the node as a whole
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


class AxisCheck:
    """The checks of one axis, in the order the bridge's start-up meets them."""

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

    def run(self) -> AxisReport:
        if self.device_type():
            for step in (self.identity, self.state, self.objects, self.modes, self.homing, self.heartbeat,
                         self.watchdog, self.units, self.interpolation_period, self.quick_stop):
                step()
        return self.report

    def device_type(self) -> bool:
        add, nid = self.report.add, self.axis.node_id
        try:
            value = self.read(cia402.DEVICE_TYPE, 0)
        except Absent as exc:
            add("block", "0x1000", f"node {nid} answers nothing ({exc}): is the drive powered, its node id set "
                                   f"to {nid}, the bit rate right?")
            return False
        if value & 0xFFFF != CIA402_PROFILE:
            add("block", "0x1000", f"device type 0x{value:08X} ({device_type_text(value)}) is not a CiA 402 drive")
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
                add("block" if sub in expected or sub == 1 else "info", f"0x1018:{sub}", f"{name} unreadable: {exc}")
        shown = ", ".join(f"{IDENTITY_FIELDS[k]} 0x{v:X}" for k, v in seen.items())
        wrong = [f"{IDENTITY_FIELDS[k]} 0x{seen[k]:X}, expected 0x{v:X}" for k, v in expected.items()
                 if k in seen and seen[k] != v]
        if wrong:
            add("block", "0x1018", f"identity differs from axes.{self.axis.name}.identity: " + "; ".join(wrong))
        else:
            add("ok", "0x1018", shown + (" (as configured)" if expected else
                                         " (no identity configured: any CiA 402 drive is accepted)"))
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
                elif exc.code != 0x0601_0001:          # write-only: it exists
                    odd.append(f"0x{index:04X}:{sub} ({what}): {exc}")
            except canopen.SdoCommunicationError:
                odd.append(f"0x{index:04X}:{sub} ({what}): no answer")
        if missing:
            self.report.add("block", "", "the start-up needs objects the drive lacks: " + ", ".join(missing))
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
            add("warn", "0x6041", f"statusword 0x{sw:04X}: {name} now: another master is driving this axis")
        elif name in (cia402.FAULT, cia402.FAULT_REACTION_ACTIVE):
            try:
                code = self.read(cia402.ERROR_CODE, 0, "<H")
                why = f"error code 0x{code:04X} {emcy_text(code)}"
            except Absent:
                why = "no 0x603F"
            add("warn", "0x6041", f"statusword 0x{sw:04X}: {name} ({why}); the bridge resets it on enable")
        else:
            add("ok", "0x6041", f"statusword 0x{sw:04X}: {name}")

    def modes(self) -> None:
        add, mode = self.report.add, self.axis.mode
        try:
            bits = self.read(0x6502, 0)
        except Absent as exc:
            add("warn", "0x6502", f"supported drive modes unreadable ({exc}); the bridge's read-back of 0x6060 "
                                  f"decides")
            return
        listed = ", ".join(supported_modes_text(bits)) or "none"
        missing = [name for name, number in ((mode, MODE_NUMBER[mode]), ("hm", HOMING_MODE))
                   if not bits >> (number - 1) & 1]
        if missing:
            add("block", "0x6502", f"supported modes 0x{bits:08X} ({listed}) lack {', '.join(missing)}, which "
                                   f"axes.{self.axis.name} needs")
        else:
            add("ok", "0x6502", f"supported modes: {listed}")

    def homing(self) -> None:
        add, method = self.report.add, self.axis.homing_method
        try:
            count = self.read(0x60E3, 0, "<B")
            methods = [self.read(0x60E3, sub, "<b") for sub in range(1, count + 1)]
        except Absent:
            add("info", "0x60E3", f"the drive does not list its homing methods; the bridge writes 0x6098 = "
                                  f"{method} and reads it back")
            return
        if method not in methods:
            add("block", "0x60E3", f"homing method {method} (axes.{self.axis.name}.homing_method) is not among the "
                                   f"drive's {methods}")
        else:
            add("ok", "0x60E3", f"homing method {method} supported (drive lists {methods})")

    def heartbeat(self) -> None:
        try:
            ms = self.read(cia402.HEARTBEAT_TIME, 0, "<H")
        except Absent:
            return                      # reported with the objects the start-up needs
        self.report.add("info", "0x1017", f"heartbeat producer {ms} ms now" + (" (off)" if not ms else "")
                        + f"; the bridge writes {self.config.cycle.heartbeat_producer_ms} ms")

    def watchdog(self) -> None:
        """What makes the drive stop by itself when the master vanishes (the bridge writes both)."""
        add = self.report.add
        try:
            add("info", "0x1016", f"consumer heartbeat: {self.read(cia402.CONSUMER_HEARTBEAT, 0, '<B')} entries")
        except Absent:
            pass
        try:
            option = self.read(cia402.ABORT_CONNECTION, 0, "<h")
            want = self.axis.drive.abort_connection_option
            add("info", "0x6007", f"abort connection option {option} ({ABORT_CONNECTION.get(option, 'manufacturer')}) "
                                  f"now; the bridge writes {want} ({ABORT_CONNECTION.get(want)})")
        except Absent:
            pass

    def units(self) -> None:
        """0x60A8/0x60A9 against axes.NAME.position_unit / velocity_unit, as the start-up does."""
        add, drive, where = self.report.add, self.axis.drive, f"axes.{self.axis.name}"
        for index, velocity in ((cia402.SI_UNIT_POSITION, False), (cia402.SI_UNIT_VELOCITY, True)):
            try:
                code = self.read(index, 0)
            except Absent:
                continue
            problem = unit_mismatch(drive, where, index, code, velocity)
            unit = drive.velocity_unit if velocity else drive.position_unit
            if problem is None:
                add("ok", f"0x{index:04X}", f"{'velocity' if velocity else 'position'} unit {si_unit_text(code)}; "
                                           f"configured {unit!r}")
            elif drive.commissioning:      # the start-up writes these first, then checks the unit
                add("warn", f"0x{index:04X}", f"{problem} (before the configured commissioning writes)")
            else:
                add("block", f"0x{index:04X}", problem)
        for index, name in ((0x608F, "position encoder resolution"), (0x6091, "gear ratio"), (0x6092, "feed constant")):
            try:
                ratio = (self.read(index, 1), self.read(index, 2))
            except Absent:
                continue
            add("info", f"0x{index:04X}", f"{name} {ratio[0]}:{ratio[1]}")

    def interpolation_period(self) -> None:
        try:
            value, exponent = self.read(cia402.INTERPOLATION_PERIOD, 1, "<B"), self.read(cia402.INTERPOLATION_PERIOD, 2, "<b")
        except Absent:
            return
        period, cycle_s = value * 10.0 ** exponent, self.config.cycle.period_s
        if self.axis.drive.interpolation_period:
            self.report.add("info", "0x60C2", f"interpolation period {period * 1000:g} ms now; the bridge writes "
                                              f"{cycle_s * 1000:g} ms")
            return
        same = math.isclose(period, cycle_s, rel_tol=1e-6)
        self.report.add("ok" if same else "warn", "0x60C2", f"interpolation period {period * 1000:g} ms"
                        + ("" if same else f"; the bridge's cycle is {cycle_s * 1000:g} ms and "
                                           f"axes.{self.axis.name}.interpolation_period = false"))

    def quick_stop(self) -> None:
        try:
            code = self.read(cia402.QUICK_STOP_OPTION, 0, "<h")
        except Absent:
            return
        want = self.axis.drive.quick_stop_option
        self.report.add("info", "0x605A", f"quick stop option {code} ({QUICK_STOP_OPTIONS.get(code, 'manufacturer')})"
                                          f" now; the bridge writes {want}")


def run_check(args) -> int:
    from armctl.can_cmd import UsageError, emit, timeout_s
    config = load_bridge_config(args.bridge_config)       # a bad file: ConfigError naming the field, exit 2
    names = list(config.axes)
    if args.axes:
        names = [n.strip() for n in args.axes.split(",")]
        unknown = [n for n in names if n not in config.axes]
        if unknown:
            raise UsageError("--axes", f"unknown {', '.join(unknown)}; expected names from {', '.join(config.axes)}")
    where = bus_args(args)
    with Master(open_bus(where), timeout_s(args)) as master:
        found, _ = probe(master, list(range(1, 128)), timeout_s(args))
        reports = [AxisCheck(master, config.axes[n], config).run() for n in names]
    configured = {a.node_id for a in config.axes.values()}
    result = {"bus": vars(where), "axes": [_as_dict(r) for r in reports],
              "other_nodes": sorted(set(found) - configured), "problems": []}
    master_id = getattr(config.cycle, "master_node_id", None)
    if master_id in found:
        result["problems"].append(f"node {master_id} answers SDO, but cycle.master_node_id = {master_id} is the "
                                  f"bridge's own heartbeat id")
    result["blockers"] = sum(r.blocked for r in reports) + len(result["problems"])
    emit(args, result, _print_check)
    return 1 if result["blockers"] else 0


def _as_dict(report: AxisReport) -> dict:
    return {"axis": report.axis, "node": report.node, "ok": not report.blocked,
            "findings": [vars(f) for f in report.findings]}


MARKS = {"ok": ("ok", "green"), "info": ("  ", "dim"), "warn": ("!!", "yellow"), "block": ("XX", "bold red")}


def _print_check(result: dict) -> None:
    from rich.markup import escape

    from armctl.can_cmd import console
    out = console()
    for axis in result["axes"]:
        verdict = "[green]ready[/]" if axis["ok"] else "[bold red]BLOCKED[/]"
        out.print(f"[bold]{axis['axis']}[/] (node {axis['node']}): {verdict}")
        for f in axis["findings"]:
            mark, style = MARKS[f["level"]]
            obj = f"{f['object']:>7} " if f["object"] else " " * 8
            out.print(f"  [{style}]{mark}[/] {obj}{escape(f['message'])}")
    for problem in result["problems"]:
        out.print(f"[bold red]XX[/] {escape(problem)}")
    if result["other_nodes"]:
        out.print(f"other nodes on the bus, not in bridge.toml: {', '.join(map(str, result['other_nodes']))}")
    if result["blockers"]:
        out.print(f"[bold red]{result['blockers']} problem(s) would block the start-up[/]")
    else:
        out.print("[green]nothing blocks the start-up[/] (warnings above are worth a look)")
