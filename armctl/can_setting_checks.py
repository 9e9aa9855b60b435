"""`armctl can check`, the settings: the modes, homing method, heartbeat, watchdog, units,
interpolation period and quick stop option of one axis against what the bridge needs or writes.
"""

from __future__ import annotations

import math

from armctl.can_codec import si_unit_text, supported_modes_text
from armctl.can_drive_checks import Absent, AxisReader
from services.motor_bridge.commissioning import unit_mismatch
from services.motor_bridge.protocol import cia402

MODE_NUMBER = {"csp": 8, "csv": 9}
HOMING_MODE = 6
QUICK_STOP_OPTIONS = {
    0: "disable drive function",
    1: "slow down ramp, then SWITCH ON DISABLED",
    2: "quick stop ramp, then SWITCH ON DISABLED",
    3: "current limit, then SWITCH ON DISABLED",
    4: "voltage limit, then SWITCH ON DISABLED",
    5: "slow down ramp, stay QUICK STOP ACTIVE",
    6: "quick stop ramp, stay QUICK STOP ACTIVE",
    7: "current limit, stay QUICK STOP ACTIVE",
    8: "voltage limit, stay QUICK STOP ACTIVE",
}
ABORT_CONNECTION = {0: "no action", 1: "fault", 2: "disable voltage", 3: "quick stop"}
INTERPOLATION_PERIOD = 0x60C2


class SettingChecks(AxisReader):
    """The drive's settings against axes.NAME and the cycle of bridge.toml."""

    def modes(self) -> None:
        add, mode = self.report.add, self.axis.mode
        try:
            bits = self.read(0x6502, 0)
        except Absent as exc:
            add(
                "warn",
                "0x6502",
                f"supported drive modes unreadable ({exc}); the bridge's read-back of 0x6060 "
                f"decides",
            )
            return
        listed = ", ".join(supported_modes_text(bits)) or "none"
        missing = [
            name
            for name, number in ((mode, MODE_NUMBER[mode]), ("hm", HOMING_MODE))
            if not bits >> (number - 1) & 1
        ]
        if missing:
            add(
                "block",
                "0x6502",
                f"supported modes 0x{bits:08X} ({listed}) lack {', '.join(missing)}, which "
                f"axes.{self.axis.name} needs",
            )
        else:
            add("ok", "0x6502", f"supported modes: {listed}")

    def homing(self) -> None:
        add, method = self.report.add, self.axis.homing_method
        try:
            count = self.read(0x60E3, 0, "<B")
            methods = [self.read(0x60E3, sub, "<b") for sub in range(1, count + 1)]
        except Absent:
            add(
                "info",
                "0x60E3",
                f"the drive does not list its homing methods; the bridge writes 0x6098 = "
                f"{method} and reads it back",
            )
            return
        if method not in methods:
            add(
                "block",
                "0x60E3",
                f"homing method {method} (axes.{self.axis.name}.homing_method) is not among the "
                f"drive's {methods}",
            )
        else:
            add("ok", "0x60E3", f"homing method {method} supported (drive lists {methods})")

    def heartbeat(self) -> None:
        try:
            ms = self.read(cia402.HEARTBEAT_TIME, 0, "<H")
        except Absent:
            return  # reported with the objects the start-up needs
        self.report.add(
            "info",
            "0x1017",
            f"heartbeat producer {ms} ms now"
            + (" (off)" if not ms else "")
            + f"; the bridge writes {self.config.cycle.heartbeat_producer_ms} ms",
        )

    def watchdog(self) -> None:
        """What makes the drive stop by itself when the master vanishes (the bridge writes both)."""
        add = self.report.add
        try:
            add(
                "info",
                "0x1016",
                f"consumer heartbeat: {self.read(cia402.CONSUMER_HEARTBEAT, 0, '<B')} entries",
            )
        except Absent:
            pass
        try:
            option = self.read(cia402.ABORT_CONNECTION, 0, "<h")
            want = self.axis.drive.abort_connection_option
            add(
                "info",
                "0x6007",
                f"abort connection option {option} "
                f"({ABORT_CONNECTION.get(option, 'manufacturer')}) "
                f"now; the bridge writes {want} ({ABORT_CONNECTION.get(want)})",
            )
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
                add(
                    "ok",
                    f"0x{index:04X}",
                    f"{'velocity' if velocity else 'position'} unit {si_unit_text(code)}; "
                    f"configured {unit!r}",
                )
            elif drive.commissioning:  # the start-up writes these first, then checks the unit
                add(
                    "warn",
                    f"0x{index:04X}",
                    f"{problem} (before the configured commissioning writes)",
                )
            else:
                add("block", f"0x{index:04X}", problem)
        for index, name in (
            (0x608F, "position encoder resolution"),
            (0x6091, "gear ratio"),
            (0x6092, "feed constant"),
        ):
            try:
                ratio = (self.read(index, 1), self.read(index, 2))
            except Absent:
                continue
            add("info", f"0x{index:04X}", f"{name} {ratio[0]}:{ratio[1]}")

    def interpolation_period(self) -> None:
        try:
            value, exponent = (
                self.read(cia402.INTERPOLATION_PERIOD, 1, "<B"),
                self.read(cia402.INTERPOLATION_PERIOD, 2, "<b"),
            )
        except Absent:
            return
        period, cycle_s = value * 10.0**exponent, self.config.cycle.period_s
        if self.axis.drive.interpolation_period:
            self.report.add(
                "info",
                "0x60C2",
                f"interpolation period {period * 1000:g} ms now; the bridge writes "
                f"{cycle_s * 1000:g} ms",
            )
            return
        same = math.isclose(period, cycle_s, rel_tol=1e-6)
        self.report.add(
            "ok" if same else "warn",
            "0x60C2",
            f"interpolation period {period * 1000:g} ms"
            + (
                ""
                if same
                else f"; the bridge's cycle is {cycle_s * 1000:g} ms and "
                f"axes.{self.axis.name}.interpolation_period = false"
            ),
        )

    def quick_stop(self) -> None:
        try:
            code = self.read(cia402.QUICK_STOP_OPTION, 0, "<h")
        except Absent:
            return
        want = self.axis.drive.quick_stop_option
        self.report.add(
            "info",
            "0x605A",
            f"quick stop option {code} ({QUICK_STOP_OPTIONS.get(code, 'manufacturer')})"
            f" now; the bridge writes {want}",
        )
